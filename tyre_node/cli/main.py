"""The `tyre` command: one subcommand per module in this package (the demo's is `tyre_node.demo.main`).

Each subcommand module defines `run(args) -> int` (a `UserError` it raises is printed, exit status
2) and, when it has them, `add_arguments(parser)` and an `EPILOG` (shown verbatim after the options
by `--help`). Modules are imported only when their subcommand runs.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from tyre_node import __version__
from tyre_node.cli import UserError

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    # name: (module, one-line help shown before the module is imported)
    "mf": ("tyre_node.cli.mf", "evaluate the Magic Formula of a .tir file over a CSV of operating points"),
    "node": ("tyre_node.cli.node", "run the tyre node (ROS 2) serving pacejka, brush and fused forces"),
    "sim": ("tyre_node.cli.sim", "run the embedded vehicle simulator (publishes wheel states and reference forces)"),
    "bag": ("tyre_node.cli.bag", "inspect, export and repair recorded MCAP bags"),
    "train": ("tyre_node.cli.train", "train the fusion network from recorded bags"),
    "eval": ("tyre_node.cli.eval", "cross-validate the fusion on plants, manoeuvres and roads it has not seen"),
    "fit": ("tyre_node.cli.fit", "refit the Magic Formula from recorded bags and write a .tir"),
    "demo": ("tyre_node.demo.main", "run the main job on the embedded default"),
}


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tyre", description="tyre_node: Magic Formula, brush and fused tyre forces over ROS 2.")
    parser.add_argument("--version", action="version", version=f"tyre_node {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        if name == selected:
            command = importlib.import_module(module)
            p.epilog = getattr(command, "EPILOG", None)
            if hasattr(command, "add_arguments"):
                command.add_arguments(p)
    return parser


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Everything from `--ros-args` on belongs to rclpy, not to argparse."""
    argv = list(argv)
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return argv, []


def main(argv: Sequence[str] | None = None) -> int:
    own, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    selected = own[0] if own and own[0] in SUBCOMMANDS else None
    parser = build_parser(selected)
    args = parser.parse_args(own)
    if args.command is None:
        parser.print_help()
        return 2
    args.ros_args = ros_args
    try:
        return int(importlib.import_module(SUBCOMMANDS[args.command][0]).run(args) or 0)
    except UserError as err:
        print(f"tyre {args.command}: error: {err}", file=sys.stderr)
        return 2


def node_main() -> int:
    """`ros2 run tyre_node tyre_node [--ros-args ...]` entry point."""
    return main(["node", *sys.argv[1:]])


if __name__ == "__main__":
    sys.exit(main())
