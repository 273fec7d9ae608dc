"""`tyre sim`: run the embedded vehicle simulator and publish on the node's topics."""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys

from tyre_node import contract
from tyre_node.cli import UserError
from tyre_node.sim.maneuvers import MANEUVERS, describe_maneuvers
from tyre_node.sim.plant import DEFAULT_NOISE_STD, DEFAULT_SCALING, ROADS

HELP = "run the embedded vehicle simulator (publishes wheel states and reference forces)"

EPILOG = """\
examples:
  tyre sim --list
  tyre sim --maneuver step_steer --ros-args -r __ns:=/vehicle
  tyre sim --maneuver random --duration 120 --seed 3 --realtime-factor 5 --road wet_patch
  tyre sim --maneuver steady_circle -p radius=100 -p acceleration=0.2 --ideal-plant

The run publishes in its namespace %s (%s) and
%s (%s) for w in %s, all with the
sample's simulation time as stamp, and /clock, so the node can run with use_sim_time:=true.
The plant tyre differs from the node's on purpose (see tyre_node/sim/plant.py):
default scaling %s, slip relaxation, sensor noise std %s (Fx Fy Fz N, Mx My Mz N m).
roads: %s
""" % (contract.state_topic("<w>"), contract.STATE_TYPE, contract.reference_topic("<w>"), contract.WRENCH_TYPE,
       " ".join(contract.WHEELS), " ".join(f"{k}={v}" for k, v in DEFAULT_SCALING.items()),
       " ".join(f"{s:g}" for s in DEFAULT_NOISE_STD), ", ".join(ROADS))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--list", action="store_true", help="list the manoeuvres, one line each, and exit")
    parser.add_argument("--maneuver", "-m", default="random", metavar="NAME",
                        help=f"manoeuvre to drive (default: random); one of {', '.join(MANEUVERS)}")
    parser.add_argument("--param", "-p", action="append", default=[], metavar="KEY=VALUE",
                        help="override a manoeuvre parameter, e.g. -p radius=60 (repeatable; see --list-params)")
    parser.add_argument("--list-params", action="store_true", help="print the chosen manoeuvre's parameters and exit")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds (default: the manoeuvre's own, see --list)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                        help="publication rate of states and references (default: 100)")
    parser.add_argument("--internal-rate", type=float, default=1000.0, metavar="HZ",
                        help="integration rate, rounded up to a multiple of --rate (default: 1000)")
    parser.add_argument("--seed", type=int, default=0, metavar="N",
                        help="seed of the random manoeuvre and the sensor noise (default: 0)")
    parser.add_argument("--realtime-factor", type=float, default=1.0, metavar="X",
                        help="simulated seconds per wall second: 1 = real time (default), 10 = ten times "
                             "faster, 0 = as fast as possible")
    parser.add_argument("--road", default=None, metavar="NAME",
                        help=f"road friction map (default: the manoeuvre's, usually dry); one of {', '.join(ROADS)}")
    parser.add_argument("--plant-tir", default=None, metavar="FILE",
                        help="the real tyre's .tir (default: the package default, the node's default tyre)")
    parser.add_argument("--scale", action="append", default=[], metavar="NAME=VALUE",
                        help="set an MF scaling factor of the real tyre, e.g. --scale LMUY=0.9 (repeatable; "
                             "replaces that factor's default mismatch)")
    parser.add_argument("--ideal-plant", action="store_true",
                        help="no mismatch: no scaling, no relaxation, no noise (reference = steady MF)")
    parser.add_argument("--no-transient", action="store_true", help="no slip relaxation in the real tyre")
    parser.add_argument("--noise-scale", type=float, default=1.0, metavar="X",
                        help="multiply the reference sensor noise by X (0 = none; default: 1)")
    parser.add_argument("--hide-road-friction", action="store_true",
                        help="do not publish the road_friction channel (the road becomes unobserved)")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                        help="wait up to S seconds for a subscriber on every state topic before starting")
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress bar")


def _key_values(items: list[str], what: str) -> dict[str, str]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"{what} must look like KEY=VALUE, got {item!r}")
        out[key.strip()] = value.strip()
    return out


def _plant_config(args):
    from tyre_node.sim.plant import PlantConfig
    if not (args.noise_scale >= 0 and math.isfinite(args.noise_scale)):
        raise UserError("--noise-scale must be a finite number >= 0")
    scales = {}
    for key, value in _key_values(args.scale, "--scale").items():
        try:
            scales[key] = float(value)
        except ValueError:
            raise UserError(f"--scale {key} needs a number, got {value!r}") from None
    if args.ideal_plant:
        return dataclasses.replace(PlantConfig.ideal(args.plant_tir), scaling=scales,
                                   hide_road_friction=args.hide_road_friction)
    return PlantConfig(tir_path=args.plant_tir, scaling={**DEFAULT_SCALING, **scales},
                       transient=not args.no_transient,
                       noise_std=tuple(s * args.noise_scale for s in DEFAULT_NOISE_STD),
                       hide_road_friction=args.hide_road_friction)


def _build(args):
    """The simulator and its sample count, or UserError: all checks happen before ROS starts."""
    from tyre_node.sim.integrator import Simulator
    from tyre_node.sim.maneuvers import make_maneuver
    for name in ("rate", "internal_rate"):
        value = getattr(args, name)
        if not (value > 0 and math.isfinite(value)):
            raise UserError(f"--{name.replace('_', '-')} must be a positive number")
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise UserError("--duration must be a positive number of seconds")
    if not (args.realtime_factor >= 0 and math.isfinite(args.realtime_factor)):
        raise UserError("--realtime-factor must be a finite number >= 0")
    try:
        maneuver = make_maneuver(args.maneuver, **_key_values(args.param, "--param"))
        plant = _plant_config(args)
        sim = Simulator(maneuver, seed=args.seed, rate=args.rate, road_name=args.road, plant=plant,
                        internal_rate=args.internal_rate)
    except (ValueError, KeyError, OSError) as exc:  # includes the .tir reader's errors
        raise UserError(exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)) from None
    duration = maneuver.default_duration if args.duration is None else args.duration
    return sim, max(1, int(round(duration * args.rate)))


def _progress(total: int, quiet: bool):
    if quiet or not sys.stderr.isatty():
        return None, None
    from tqdm import tqdm
    bar = tqdm(total=total, unit="sample", desc="tyre sim", leave=False)

    def update(k: int, sample) -> None:
        bar.update(1)
        if k % 50 == 0:
            v = sample.vehicle
            bar.set_postfix_str(f"t={sample.t:6.2f}s v={v[6]:5.2f}m/s ay={v[9]:+5.2f}m/s2")
    return bar, update


def run(args) -> int:
    if args.list:
        print("\n".join(describe_maneuvers()))
        return 0
    sim, n_samples = _build(args)  # a UserError here comes before ROS starts
    if args.list_params:
        for key, value in sim.maneuver.params().items():
            print(f"{key} = {value:g}")
        return 0

    import rclpy

    from tyre_node.sim import publisher
    rclpy.init(args=[publisher.NODE_NAME, *args.ros_args])
    node = rclpy.create_node(publisher.NODE_NAME)
    bar, update = _progress(n_samples, args.quiet)
    try:
        node.get_logger().info(
            f"{sim.maneuver.name} on {sim.road_name}: {n_samples} samples at {sim.rate:g} Hz "
            f"(internal {sim.rate * sim.substeps:g} Hz), seed {sim.seed}, namespace {node.get_namespace()}")
        summary = publisher.run(sim, node, n_samples, args.realtime_factor,
                                wait_subscribers=args.wait_for_subscribers, on_sample=update)
    finally:
        if bar is not None:
            bar.close()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    print(summary.text())
    return 130 if summary.interrupted else 0
