"""The demo's driver: the embedded simulator running a plan of manoeuvres back to back, on ROS 2.

    python -m tyre_node.cli.demo_drive --leg random:dry:30:1 --leg braking:snow::4 \\
        --rate 200 --realtime-factor 2 --summary out/drive.json --ros-args -r __ns:=/vehicle

One process, one rclpy node ("tyre_demo_drive"), one set of publishers for the whole plan, so
discovery happens once. It publishes exactly what `tyre sim` publishes (per wheel
`wheels/<w>/state` and `wheels/<w>/force/reference` with identical stamps, and `/clock`), plus a
demo-only record `sim/vehicle` (sensor_msgs/JointState, named record of the body signals, 10 Hz
wall) that the demo's live summary shows.

Simulation time runs on across the legs: leg k starts `gap` seconds after leg k-1 ended, so every
stamp in a recording is unique (the trainer pairs states with references by stamp) and the gap
(longer than the node's `transient.max_gap`) restarts the node's transient slip state where the
vehicle is reset. After the last leg `/clock` keeps ticking for `tail` simulated seconds (or until
SIGINT), so the node's /diagnostics (timed on sim time) go on until it has caught up with every
sample sent.

With `--max-lag S` the driver never runs more than S simulated seconds ahead of the node's
`force/fused` outputs (see `Backpressure`): on a loaded machine the run slows down instead of
overflowing the node's reliable queues, so the recording stays complete.

The summary (JSON: samples published per leg, how late the pacing was) is printed and written to
`--summary` as soon as the plan is done, before the tail: the demo waits for that file.
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Sequence

from tyre_node import contract

NODE_NAME = "tyre_demo_drive"
VEHICLE_TOPIC = "sim/vehicle"
VEHICLE_PERIOD_S = 0.1   # wall seconds between sim/vehicle records
PUBLISHER_DEPTH = 1000   # reliable keep-last history: a subscriber may fall this far behind (5 s at 200 Hz)
TICK_HZ = 50.0           # /clock rate during gaps and the tail


_STOP = threading.Event()


def running() -> bool:
    """False once SIGINT / SIGTERM arrived (or rclpy was shut down)."""
    import rclpy
    return not _STOP.is_set() and rclpy.ok()


@dataclass(frozen=True)
class Leg:
    """One manoeuvre of the plan; duration None = the manoeuvre's default."""
    maneuver: str
    road: str
    duration: float | None = None
    seed: int = 0

    @property
    def label(self) -> str:
        return f"{self.maneuver}/{self.road}"

    def spec(self) -> str:
        return f"{self.maneuver}:{self.road}:{'' if self.duration is None else f'{self.duration:g}'}:{self.seed}"


def parse_leg(text: str) -> Leg:
    """`MANEUVER:ROAD[:DURATION[:SEED]]`, e.g. `random:dry:30:1` or `braking:snow::4`."""
    parts = text.split(":")
    if not 2 <= len(parts) <= 4 or not parts[0] or not parts[1]:
        raise ValueError(f"a leg is MANEUVER:ROAD[:DURATION[:SEED]], got {text!r}")
    duration = float(parts[2]) if len(parts) > 2 and parts[2] else None
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"leg {text!r}: the duration must be a positive number of seconds")
    seed = int(parts[3]) if len(parts) > 3 and parts[3] else 0
    return Leg(parts[0], parts[1], duration, seed)


def leg_duration(leg: Leg) -> float:
    from tyre_node.sim.maneuvers import make_maneuver
    return make_maneuver(leg.maneuver).default_duration if leg.duration is None else leg.duration


@dataclass(frozen=True)
class Schedule:
    """Where each leg sits on the simulation time axis."""
    leg: Leg
    start_s: float
    samples: int

    def end_s(self, rate: float) -> float:
        return self.start_s + self.samples / rate


def schedule(legs: Sequence[Leg], rate: float, gap_s: float) -> list[Schedule]:
    """Start time and sample count of each leg; starts are whole multiples of 1/rate."""
    out, t = [], 0.0
    for leg in legs:
        n = max(1, int(round(leg_duration(leg) * rate)))
        out.append(Schedule(leg, t, n))
        t = round((t + n / rate + gap_s) * rate) / rate
    return out


def plan_sim_seconds(legs: Sequence[Leg], rate: float, gap_s: float, tail_s: float) -> float:
    """Total simulated time of a plan, gaps and tail included (for timeouts and progress)."""
    plan = schedule(legs, rate, gap_s)
    return plan[-1].end_s(rate) + tail_s if plan else tail_s


class Backpressure:
    """Keeps the driver at most `max_lag_s` of sim time ahead of the node's outputs.

    A real vehicle sim does not wait for anyone; the demo's driver does, so that on a loaded machine
    the node's reliable queues never overflow and the recording stays complete: before a sample of
    time t goes out, the node's latest `wheels/<w>/force/fused` stamp must be >= t - max_lag_s.
    """

    def __init__(self, node, wheel: str, max_lag_s: float, stall_s: float = 20.0) -> None:
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.max_lag_s, self.stall_s = max_lag_s, stall_s
        self.latest_s = -math.inf
        self.waited_s = 0.0
        self._sub = node.create_subscription(WrenchStamped, contract.force_topic(wheel, contract.FUSED),
                                             self._on_output,
                                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def _on_output(self, msg) -> None:
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if stamp > self.latest_s:
            self.latest_s = stamp

    def wait(self, t: float, leg_start_s: float) -> None:
        """Block until the node's outputs reach t - max_lag_s (nothing is required in a leg's first
        max_lag_s: the outputs of the previous leg are all older than the gap)."""
        need = t - self.max_lag_s
        if need < leg_start_s or self.latest_s >= need:
            return
        start = time.monotonic()
        while self.latest_s < need and running():
            if time.monotonic() - start > self.stall_s:
                raise RuntimeError(f"the node's outputs stalled at t = {self.latest_s:.3f} s "
                                   f"(the driver is at t = {t:.3f} s) for {self.stall_s:.0f} s")
            time.sleep(0.0005)
        self.waited_s += time.monotonic() - start


@dataclass
class LegResult:
    label: str
    start_s: float
    samples: int
    published: int
    late: int


class _Pacer:
    """Maps simulation time to wall time by the real-time factor (0: as fast as possible)."""

    def __init__(self, factor: float) -> None:
        self.factor, self.wall0, self.t0 = factor, time.monotonic(), 0.0

    def wait(self, t: float, period: float) -> bool:
        """Sleep until `t` is due; True if it was already late by more than half a period."""
        if self.factor <= 0:
            return False
        delay = self.wall0 + (t - self.t0) / self.factor - time.monotonic()
        if delay > 0:
            time.sleep(delay)
            return False
        return delay < -0.5 * period / self.factor


def _vehicle_record(sample, leg_index: int):
    from sensor_msgs.msg import JointState

    from tyre_node.sim.integrator import VEHICLE_SIGNALS
    from tyre_node.sim.publisher import stamp_of
    msg = JointState()
    msg.header.stamp = stamp_of(sample.t)
    msg.header.frame_id = "vehicle"
    msg.name = ["t", "leg", *VEHICLE_SIGNALS]
    msg.position = [float(sample.t), float(leg_index), *(float(v) for v in sample.vehicle)]
    return msg


def drive(node, legs: Sequence[Leg], rate: float, realtime_factor: float, gap_s: float, tail_s: float,
          wait_s: float, internal_rate: float = 1000.0,
          on_plan_done: Callable[[list[LegResult], float], None] | None = None,
          backpressure: "Backpressure | None" = None) -> list[LegResult]:
    """Publish the whole plan on `node` (rclpy initialised), call `on_plan_done(results, wall seconds
    from the first sample)`, then tick
    /clock for `tail_s` simulated seconds (or until shutdown); returns what each leg published."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from tyre_node.sim.integrator import Simulator
    from tyre_node.sim.maneuvers import make_maneuver
    from tyre_node.sim.publisher import SimPublisher, stamp_of

    plan = schedule(legs, rate, gap_s)
    sims = [Simulator(make_maneuver(s.leg.maneuver), seed=s.leg.seed, rate=rate, road_name=s.leg.road,
                      internal_rate=internal_rate, start_time=s.start_s) for s in plan]
    pub = SimPublisher(node, sims[0].channels, depth=PUBLISHER_DEPTH)
    vehicle_pub = node.create_publisher(JointState, VEHICLE_TOPIC, 10)
    if wait_s > 0 and not _wait_for_node(node, pub, wait_s):
        raise RuntimeError(f"the node did not subscribe to every wheel's state and reference topics "
                           f"within {wait_s:.0f} s (is it up?)")
    pacer, results, last_vehicle = _Pacer(realtime_factor), [], 0.0
    for i, (item, sim) in enumerate(zip(plan, sims, strict=True)):
        result = LegResult(item.leg.label, item.start_s, item.samples, 0, 0)
        results.append(result)
        node.get_logger().info(f"leg {i + 1}/{len(plan)}: {item.leg.label} seed {item.leg.seed}, "
                               f"{item.samples} samples from t = {item.start_s:.2f} s")
        if i > 0:  # /clock through the gap, so the node's sim-time timers keep running
            _tick_range(pub.clock, Clock, stamp_of, pacer, plan[i - 1].end_s(rate), item.start_s)
        for _ in range(item.samples):
            if not running():
                return results
            sample = sim.next_sample()
            if backpressure is not None:
                backpressure.wait(sample.t, item.start_s)
            result.late += pacer.wait(sample.t, 1.0 / rate)
            pub.publish(sample)
            result.published += 1
            now = time.monotonic()
            if now - last_vehicle >= VEHICLE_PERIOD_S:
                vehicle_pub.publish(_vehicle_record(sample, i))
                last_vehicle = now
    pub.flush(timeout=5.0)
    if on_plan_done is not None:
        on_plan_done(results, time.monotonic() - pacer.wall0)
    end = plan[-1].end_s(rate)
    _tick_range(pub.clock, Clock, stamp_of, pacer, end, end + tail_s)
    return results


def _wait_for_node(node, pub, timeout: float) -> bool:
    """Every state and reference topic matched by a subscriber (the node); /clock too if the node
    uses sim time (waited for a second at most: a node on wall time does not subscribe to it)."""
    deadline = time.monotonic() + timeout
    publishers = [*pub.states, *pub.references]
    while any(p.get_subscription_count() == 0 for p in publishers):
        if time.monotonic() > deadline or not running():
            return False
        time.sleep(0.02)
    clock_deadline = time.monotonic() + 1.0
    while pub.clock.get_subscription_count() == 0 and time.monotonic() < clock_deadline:
        time.sleep(0.02)
    time.sleep(0.2)  # the reverse direction (the node's readers seeing us) settles too
    return True


def _tick_range(clock_pub, Clock, stamp_of, pacer, t_from: float, t_to: float) -> None:
    n = int(math.floor((t_to - t_from) * TICK_HZ))
    for k in range(1, n + 1):
        if not running():
            return
        t = t_from + k / TICK_HZ
        pacer.wait(t, 1.0 / TICK_HZ)
        clock_pub.publish(Clock(clock=stamp_of(t)))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tyre_node.cli.demo_drive", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--leg", action="append", type=parse_leg, required=True, metavar="MANEUVER:ROAD[:S[:SEED]]",
                   help="a manoeuvre of the plan (repeatable, driven in order)")
    p.add_argument("--rate", type=float, default=200.0, help="samples per second (default: %(default)s)")
    p.add_argument("--internal-rate", type=float, default=1000.0, help="integration rate (default: %(default)s)")
    p.add_argument("--realtime-factor", type=float, default=1.0, help="sim seconds per wall second (0: max)")
    p.add_argument("--gap", type=float, default=1.0, help="sim seconds between legs (default: %(default)s)")
    p.add_argument("--tail", type=float, default=1.5,
                   help="sim seconds of /clock after the plan, or until SIGINT (default: %(default)s)")
    p.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the node's subscriptions")
    p.add_argument("--summary", type=Path, default=None, help="write the per-leg result as JSON here")
    p.add_argument("--max-lag", type=float, default=0.0, metavar="S",
                   help="never run more than S sim seconds ahead of the node's force/fused outputs "
                        "(0: do not wait for the node, like a real vehicle sim; default)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from tyre_node.cli.main import split_ros_args
    own, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(own)
    if not (args.rate > 0 and args.realtime_factor >= 0 and args.gap >= 0 and args.tail >= 0):
        print("demo_drive: error: --rate must be > 0 and --realtime-factor, --gap, --tail >= 0", file=sys.stderr)
        return 2
    try:
        schedule(args.leg, args.rate, args.gap)
    except (ValueError, KeyError) as exc:
        print(f"demo_drive: error: {exc}", file=sys.stderr)
        return 2
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    # SIGINT / SIGTERM end the run between two messages (rclpy's own handlers would invalidate the
    # context under a publish in progress)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: _STOP.set())
    rclpy.init(args=[NODE_NAME, *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(NODE_NAME)
    backpressure = Backpressure(node, "fl", args.max_lag) if args.max_lag > 0 else None
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=_spin, args=(executor,), name="drive-spin", daemon=True)
    spinner.start()
    done: dict = {}

    def plan_done(results: list[LegResult], wall_s: float) -> None:
        done.update(_summary(results, args, wall_s,
                             backpressure.waited_s if backpressure is not None else 0.0))
        if args.summary is not None:  # written atomically: the demo polls for it
            tmp = args.summary.with_suffix(".tmp")
            tmp.write_text(json.dumps(done, indent=1), encoding="utf-8")
            tmp.replace(args.summary)
        print(json.dumps(done), flush=True)

    try:
        drive(node, args.leg, args.rate, args.realtime_factor, args.gap, args.tail, args.wait,
                        args.internal_rate, on_plan_done=plan_done, backpressure=backpressure)
    except KeyboardInterrupt:  # SIGINT: the end of the tail, or an interrupted plan
        pass
    except RuntimeError as exc:
        print(f"demo_drive: error: {exc}", file=sys.stderr)
        return 1
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
        spinner.join(timeout=2.0)
    if not done:  # interrupted during the plan
        return 130
    return 0 if done["complete"] else 130


def _spin(executor) -> None:
    try:
        executor.spin()
    except Exception:  # noqa: BLE001, S110 — the context was shut down while spinning
        pass


def _summary(results: list[LegResult], args: argparse.Namespace, wall_s: float, waited_s: float) -> dict:
    complete = len(results) == len(args.leg) and all(r.published == r.samples for r in results)
    return {"complete": complete, "rate": args.rate, "realtime_factor": args.realtime_factor,
            "max_lag_s": args.max_lag, "waited_for_node_s": waited_s, "wall_s": wall_s,
            "legs": [asdict(r) for r in results]}


if __name__ == "__main__":
    sys.exit(main())
