"""``tentacle analyze BAG... [-o DIR] [--json]``: compute the trial report from bags, print it, write its files.

The report (``report.md``, ``report.json``, ``fig8.png``, ``fig9.png``) goes next to the bags unless
``-o`` names a folder: for one bag ``<bag>_report/`` beside it, for several ``report/`` in the folder
that holds them (their common parent). The command says where on stderr, so ``--json`` output stays
one JSON document.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from tentacle_core.analysis.compute import AnalysisError, analyze
from tentacle_core.analysis.report import markdown, write_report
from tentacle_core.bags import BagError

EXIT_DONE, EXIT_BAD_INPUT = 0, 2


def default_output_dir(bags: list[str]) -> Path:
    """Where the report goes without ``-o``: ``<bag>_report`` beside one bag, ``<common parent>/report``
    for several."""
    paths = [Path(b).resolve() for b in bags]
    if len(paths) == 1:
        return paths[0].parent / f"{paths[0].name}_report"
    return Path(os.path.commonpath([p.parent for p in paths])) / "report"


def main(argv: list[str] | None = None) -> int:
    """Print the report (Markdown, or JSON with ``--json``) and write its files; returns an exit code.

    Returns:
        0 when the report is written, 2 when a bag is missing, unreadable or not a trial bag, or the
        output folder cannot be written.
    """
    parser = argparse.ArgumentParser(prog="tentacle analyze", description="MAPE and Table-I report from trial bags")
    parser.add_argument("bags", nargs="+", help="trial bag folders")
    parser.add_argument(
        "-o",
        "--output",
        default="",
        help="folder for report.md/json, fig8.png, fig9.png (default: beside the bags)",
    )
    parser.add_argument("--json", action="store_true", help="print the JSON report instead of Markdown")
    opts = parser.parse_args(argv)
    try:
        report = analyze(opts.bags)
    except (AnalysisError, BagError) as exc:
        print(f"tentacle analyze: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out_dir = Path(opts.output) if opts.output else default_output_dir(opts.bags)
    try:
        paths = write_report(report, out_dir)
    except OSError as exc:
        print(f"tentacle analyze: cannot write the report to {out_dir} ({exc}); name a folder with -o", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(json.dumps(report.to_json(), indent=2) if opts.json else markdown(report))
    for w in report.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(
        f"tentacle analyze: report written to {out_dir} ({', '.join(p.name for p in paths.values())})", file=sys.stderr
    )
    return EXIT_DONE


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
