"""``tentacle analyze BAG... [-o DIR] [--json]``: compute the trial report from bags, print it, write its files."""

from __future__ import annotations

import argparse
import json
import sys

from tentacle_core.analysis.compute import AnalysisError, analyze
from tentacle_core.analysis.report import markdown, write_report
from tentacle_core.bags import BagError


def main(argv: list[str] | None = None) -> int:
    """Print the report (Markdown, or JSON with ``--json``) and write its files; returns an exit code."""
    parser = argparse.ArgumentParser(prog="tentacle analyze", description="MAPE and Table-I report from trial bags")
    parser.add_argument("bags", nargs="+", help="trial bag folders")
    parser.add_argument("-o", "--output", default="", help="folder for report.md/json, fig8.png, fig9.png")
    parser.add_argument("--json", action="store_true", help="print the JSON report instead of Markdown")
    opts = parser.parse_args(argv)
    try:
        report = analyze(opts.bags)
    except (AnalysisError, BagError) as exc:
        print(f"analyze: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(report.to_json(), indent=2) if opts.json else markdown(report))
    if opts.output:
        paths = write_report(report, opts.output)
        print(f"wrote {', '.join(str(p) for p in paths.values())}", file=sys.stderr)
    for w in report.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
