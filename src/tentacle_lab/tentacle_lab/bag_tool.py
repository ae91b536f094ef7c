"""``tentacle bag repair BAG [-o OUT]`` and ``tentacle bag info BAG``: damaged bags made readable.

``repair`` reads what a damaged bag still holds (every complete chunk of a bag whose recorder was
killed, or that was cut short by a full disk or a copy) and writes a closed copy with its summary and
``metadata.yaml`` rebuilt, readable by rosbags, the ``mcap`` library and Foxglove. It says what was
lost. ``info`` prints what a bag holds (topics, counts, size, whether it is complete).

Exit codes: 0 done, 2 bad input (no bag there, an empty or foreign file, nothing recoverable, the
output exists).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from tentacle_core.bags import BagError, read_messages, repair, storage_file


def _repair(opts: argparse.Namespace) -> int:
    report = repair(opts.bag, opts.output)
    if opts.json:
        print(
            json.dumps(
                {
                    "source": str(report.source),
                    "output": str(report.output),
                    "messages": report.messages,
                    "bytes_recovered": report.bytes_recovered,
                    "file_bytes": report.file_bytes,
                    "was_complete": report.was_complete,
                    "lost_counts": report.lost_counts,
                    "warning": report.warning,
                }
            )
        )
        return 0
    if report.was_complete:
        print(f"bag repair: {report.source} was complete already; copied {report.messages} message(s)")
    else:
        print(f"bag repair: {report.warning}")
    print(f"bag repair: wrote {report.output} ({report.messages} message(s), summary and metadata.yaml rebuilt)")
    return 0


def _info(opts: argparse.Namespace) -> int:
    contents = read_messages(opts.bag, topics=(), tolerant=True)
    info: dict[str, Any] = {
        "bag": str(contents.path),
        "file": str(storage_file(opts.bag)),
        "file_bytes": contents.file_bytes,
        "complete": contents.complete,
        "topics": {t: {"type": i.msgtype, "qos": i.qos, "count": i.count} for t, i in contents.topics.items()},
        "custom_data": contents.custom_data,
        "warning": contents.warning,
    }
    if opts.json:
        print(json.dumps(info))
        return 0
    state = "complete" if contents.complete else "DAMAGED (run `tentacle bag repair`)"
    print(f"{info['file']}: {contents.file_bytes / 1e6:.2f} MB, {state}")
    width = max((len(t) for t in contents.topics), default=0)
    for topic, topic_info in contents.topics.items():
        print(f"  {topic:<{width}}  {topic_info.count:>7}  {topic_info.msgtype} ({topic_info.qos})")
    if contents.warning:
        print(f"warning: {contents.warning}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``tentacle bag``: returns an exit code (0 done, 2 bad input)."""
    parser = argparse.ArgumentParser(prog="tentacle bag", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="action", required=True)
    rep = sub.add_parser("repair", help="write a readable copy of a damaged bag (summary rebuilt)")
    rep.add_argument("bag", help="rosbag2 folder or .mcap file")
    rep.add_argument("-o", "--output", default=None, help="the new bag folder (default BAG_repaired)")
    rep.add_argument("--json", action="store_true", help="print one JSON object")
    inf = sub.add_parser("info", help="what a bag holds (topics, counts, size, damage)")
    inf.add_argument("bag", help="rosbag2 folder or .mcap/.db3 file")
    inf.add_argument("--json", action="store_true", help="print one JSON object")
    opts = parser.parse_args(argv)
    try:
        return _repair(opts) if opts.action == "repair" else _info(opts)
    except BagError as exc:
        print(f"tentacle bag {opts.action}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
