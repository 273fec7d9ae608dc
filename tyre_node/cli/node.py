"""`tyre node [--ros-args ...]`: run the tyre force node until SIGINT, SIGTERM or SIGHUP."""
from __future__ import annotations

import argparse
import os

from tyre_node import contract

HELP = "run the ROS 2 tyre node: Magic Formula, brush and fused forces per wheel"

EPILOG = """\
With no params file the node runs the default profile (config/tyre_node.yaml): the default
tyre, fused = the shipped learned checkpoint (config/fusion/default.safetensors), and it
records into ./bags (-p record.enabled:=false to stop that, -p record.dir:=DIR to move it).

ROS arguments pass through after --ros-args, for example:
  tyre node --ros-args -r __ns:=/vehicle
  tyre node --ros-args --params-file config/profiles/wet.yaml
  tyre node --ros-args -p fusion.method:=sigmoid -p wheels:='[fl, fr]'

Topics (inside the namespace), per wheel w:
%s

Required state channels: slip_ratio, slip_angle [rad], vertical_load [N]. Optional:
inclination_angle, longitudinal_speed, pressure, turn_slip, road_friction, angular_speed
(defaults: the defaults.* parameters). Relative paths in a params file resolve against that
file's folder, then the package's config/ folder (never the working directory). Exit status: 0 after
SIGINT/SIGTERM/SIGHUP, 2 on a bad configuration (the reason is printed). SIGHUP (the terminal closed) stops
it like SIGTERM.
""" % contract.topic_table()


def run(args: argparse.Namespace) -> int:
    # Before numpy loads OpenBLAS: the node's matrix products are tiny (a wake-up's states x 16
    # features), and an OpenBLAS worker thread, which spin-waits between them, burned 60 % of a
    # core at 4 wheels x 1 kHz and starved the serving loop. An explicit setting is respected.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from tyre_node.ros.node import run_node

    return run_node(list(getattr(args, "ros_args", []) or []))
