"""`tyre bag info | export | repair`: inspect, tabulate and mend recordings (no ROS graph needed)."""
from __future__ import annotations

import argparse
import datetime as _dt
import sys
from pathlib import Path

from tyre_node import contract

HELP = "inspect, export or repair MCAP recordings (info | export | repair)"

_DESCRIPTION = """\
Work with the node's recordings: a recording folder (bags/<YYYYmmdd-HHMMSS>/), one .mcap file,
or any rosbag2 MCAP bag.

  tyre bag info PATH             topics, types, counts, duration, provenance, closed cleanly?
  tyre bag export PATH -o t.csv  one row per wheel sample: stamp, wheel, kappa, alpha, gamma, Fz, Vx,
                                 then Fx, Fy, Mz of pacejka, brush, fused and reference (SI, rad)
  tyre bag repair PATH [-o OUT]  rewrite a file cut short by a crash as a complete one (a folder:
                                 every unfinished file in place, keeping <file>.truncated, and a
                                 missing metadata.yaml rebuilt)
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = _DESCRIPTION
    sub = parser.add_subparsers(dest="bag_command", metavar="ACTION", required=True)
    info = sub.add_parser("info", help="summarize a recording")
    info.add_argument("path", nargs="+", type=Path, help="recording folder or .mcap file(s)")
    export = sub.add_parser("export", help="write the per-wheel-sample CSV table")
    export.add_argument("path", nargs="+", type=Path, help="recording folder or .mcap file(s)")
    export.add_argument("-o", "--output", type=Path, required=True, help="CSV file to write")
    repair = sub.add_parser("repair", help="rewrite truncated files as complete ones")
    repair.add_argument("path", type=Path, help="recording folder or .mcap file")
    repair.add_argument("-o", "--output", type=Path, default=None,
                        help="write the repaired file here (single file only; default: in place)")


def run(args: argparse.Namespace) -> int:
    from tyre_node.bag.reader import BagError

    try:
        return {"info": _info, "export": _export, "repair": _repair}[args.bag_command](args)
    except (BagError, ValueError, OSError) as exc:
        print(f"tyre bag {args.bag_command}: error: {exc}", file=sys.stderr)
        return 1


def _stamp(ns: int | None) -> str:
    if ns is None:
        return "-"
    return _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f UTC")


def _info(args: argparse.Namespace) -> int:
    from tyre_node.bag.reader import BagReader

    reader = BagReader(args.path)
    print(f"Files:          {len(reader.files)}")
    for report in reader.reports:
        state = "complete" if report.closed_cleanly else f"NOT CLOSED ({report.error})"
        print(f"  {report.path}  {report.path.stat().st_size:,} B  {report.messages:,} msgs  {state}")
    print(f"metadata.yaml:  {'yes' if reader.metadata_yaml is not None else 'no'}")
    print(f"Closed cleanly: {'yes' if reader.closed_cleanly else 'no'}")
    print(f"Duration:       {reader.duration_ns / 1e9:.3f} s")
    print(f"Start:          {_stamp(reader.start_ns)}")
    print(f"End:            {_stamp(reader.end_ns)}")
    print(f"Messages:       {reader.message_count:,}")
    print("Topics:")
    topics = sorted(reader.topics.values(), key=lambda t: t.name)
    width = max((len(t.name) for t in topics), default=0)
    for topic in topics:
        print(f"  {topic.name:<{width}}  {topic.type_name:<34} {topic.count:>10,}")
    provenance = reader.provenance
    print("Provenance:" + ("" if provenance else " none"))
    for key, value in provenance.items():
        shown = value if "\n" not in value and len(value) <= 100 else f"<{len(value)} chars>"
        print(f"  {key}: {shown}")
    attachments = reader.attachments
    if attachments:
        print("Attachments:")
        for name, data in attachments.items():
            print(f"  {name}  {len(data):,} B")
    return 0


def _export(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tyre_node.bag.export import export_csv, wheel_topics
    from tyre_node.bag.reader import BagReader

    reader = BagReader(args.path)
    topics = wheel_topics(reader)
    states = sum(reader.topics[t].count for t, (_, _, model) in topics.items() if model is None)
    if not states:
        print(f"tyre bag export: error: no {contract.state_topic('<w>', '<ns>')} topics in "
              f"{', '.join(map(str, args.path))}", file=sys.stderr)
        return 1
    with tqdm(total=states, unit="row", desc="export", disable=not sys.stderr.isatty()) as bar:
        rows = export_csv(reader, args.output, progress=bar.update)
    print(f"wrote {rows:,} rows to {args.output}")
    return 0


def _repair(args: argparse.Namespace) -> int:
    from tyre_node.bag.repair import repair

    for result in repair(args.path, args.output):
        if result.output is None:
            print(f"{result.source}: already complete ({result.messages:,} messages)")
        else:
            note = f", read stopped at {result.stopped_at}" if result.stopped_at else ""
            print(f"{result.source} -> {result.output}: {result.messages:,} messages{note}")
    return 0
