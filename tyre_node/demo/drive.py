"""The demo's driver: the embedded simulator running a plan of manoeuvres back to back, on ROS 2.

    run = DriveRun([parse_leg("random:dry:30:1"), parse_leg("braking:snow::4")], rate=200.0,
                   realtime_factor=2.0, namespace="/vehicle").start()
    ... run.summary (set once the plan is published) ...; run.stop()

A thread of the demo's process with its own rclpy context and one node ("tyre_demo_drive"), one
set of publishers for the whole plan, so discovery happens once. It publishes exactly what
`tyre sim` publishes (per wheel
`wheels/<w>/state` and `wheels/<w>/force/reference` with identical stamps, and `/clock`), plus a
demo-only record `sim/vehicle` (sensor_msgs/JointState, named record of the body signals, 10 Hz
wall) that the demo's live summary shows.

Simulation time runs on across the legs: leg k starts `gap` seconds after leg k-1 ended, so every
stamp in a recording is unique (the trainer pairs states with references by stamp) and the gap
(longer than the node's `transient.max_gap`) restarts the node's transient slip state where the
vehicle is reset. After the last leg `/clock` keeps ticking for `tail` simulated seconds (or until
`stop()`), so the node's /diagnostics (timed on sim time) go on until it has caught up with every
sample sent.

With `max_lag_s` > 0 the driver never runs more than that many simulated seconds ahead of the node's
`force/fused` outputs (see `Backpressure`): on a loaded machine the run slows down instead of
overflowing the node's reliable queues, so the recording stays complete.

The summary (samples published per leg, how late the pacing was) is set as soon as the plan is
done, before the tail: the demo waits for it, and writes it to its logs.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

from tyre_node import contract

NODE_NAME = "tyre_demo_drive"
VEHICLE_TOPIC = "sim/vehicle"
VEHICLE_PERIOD_S = 0.1   # wall seconds between sim/vehicle records
PUBLISHER_DEPTH = 1000   # reliable keep-last history: a subscriber may fall this far behind (5 s at 200 Hz)
TICK_HZ = 50.0           # /clock rate during gaps and the tail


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

    def __init__(self, node, wheel: str, max_lag_s: float, running: Callable[[], bool],
                 stall_s: float = 20.0) -> None:
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.max_lag_s, self.stall_s, self.running = max_lag_s, stall_s, running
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
        while self.latest_s < need and self.running():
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
          wait_s: float, running: Callable[[], bool], internal_rate: float = 1000.0,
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

    log = node.get_logger()
    plan = schedule(legs, rate, gap_s)
    sims = [Simulator(make_maneuver(s.leg.maneuver), seed=s.leg.seed, rate=rate, road_name=s.leg.road,
                      internal_rate=internal_rate, start_time=s.start_s) for s in plan]
    pub = SimPublisher(node, sims[0].channels, depth=PUBLISHER_DEPTH)
    vehicle_pub = node.create_publisher(JointState, VEHICLE_TOPIC, 10)
    if wait_s > 0 and not _wait_for_node(node, pub, wait_s, running):
        raise RuntimeError(f"the node did not subscribe to every wheel's state and reference topics "
                           f"within {wait_s:.0f} s (is it up?)")
    pacer, results, last_vehicle = _Pacer(realtime_factor), [], 0.0
    for i, (item, sim) in enumerate(zip(plan, sims, strict=True)):
        result = LegResult(item.leg.label, item.start_s, item.samples, 0, 0)
        results.append(result)
        log.info(f"leg {i + 1}/{len(plan)}: {item.leg.label} seed {item.leg.seed}, "
                               f"{item.samples} samples from t = {item.start_s:.2f} s")
        if i > 0:  # /clock through the gap, so the node's sim-time timers keep running
            _tick_range(pub.clock, Clock, stamp_of, pacer, plan[i - 1].end_s(rate), item.start_s, running)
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
    _tick_range(pub.clock, Clock, stamp_of, pacer, end, end + tail_s, running)
    return results


def _wait_for_node(node, pub, timeout: float, running: Callable[[], bool]) -> bool:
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


def _tick_range(clock_pub, Clock, stamp_of, pacer, t_from: float, t_to: float,
                running: Callable[[], bool]) -> None:
    n = int(math.floor((t_to - t_from) * TICK_HZ))
    for k in range(1, n + 1):
        if not running():
            return
        t = t_from + k / TICK_HZ
        pacer.wait(t, 1.0 / TICK_HZ)
        clock_pub.publish(Clock(clock=stamp_of(t)))


class DriveRun:
    """The plan driven on a thread of this process (`start()`): its own rclpy context, node and
    executor thread, so it shares nothing with the demo's monitor. `summary` is set once the plan
    is published; `stop()` ends the /clock tail (or an unfinished plan) and shuts the context down."""

    def __init__(self, legs: Sequence[Leg], rate: float, realtime_factor: float, namespace: str,
                 gap_s: float = 1.0, tail_s: float = 1.5, wait_s: float = 30.0, max_lag_s: float = 0.0,
                 internal_rate: float = 1000.0) -> None:
        if not (rate > 0 and realtime_factor >= 0 and gap_s >= 0 and tail_s >= 0):
            raise ValueError("the rate must be > 0 and the real-time factor, gap and tail >= 0")
        schedule(legs, rate, gap_s)  # ValueError / KeyError for a bad leg, before ROS starts
        self.legs, self.rate, self.realtime_factor = list(legs), rate, realtime_factor
        self.namespace, self.gap_s, self.tail_s, self.wait_s = namespace, gap_s, tail_s, wait_s
        self.max_lag_s, self.internal_rate = max_lag_s, internal_rate
        self.summary: dict | None = None
        self.error: str | None = None
        self._stop = threading.Event()
        self._context = None
        self._thread: threading.Thread | None = None

    def start(self) -> "DriveRun":
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        self._context = Context()
        rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
        thread = threading.Thread(target=self._run, name="demo-drive", daemon=True)
        # A SIGTERM can land inside Thread.start() (the demo's handler raises KeyboardInterrupt there):
        # `_thread` is set only once it started, so `stop()` never joins a thread that never started
        # (RuntimeError, exit 1 instead of the interrupted demo's 130); one that did start ends on `_stop`.
        thread.start()
        self._thread = thread
        return self

    def running(self) -> bool:
        return not self._stop.is_set() and self._context is not None and self._context.ok()

    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def check_alive(self) -> None:
        """ChildFailed with the reason if the driver ended before publishing its plan."""
        from tyre_node.demo.procs import ChildFailed

        if self.error is not None:
            raise ChildFailed(f"the simulator driver failed: {self.error}")
        if self._thread is not None and not self._thread.is_alive() and self.summary is None:
            raise ChildFailed("the simulator driver ended before its plan was published")

    def stop(self, timeout: float = 10.0) -> None:
        import rclpy

        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout)
        if self._context is not None:
            rclpy.try_shutdown(context=self._context)

    def _run(self) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        node = Node(NODE_NAME, namespace=self.namespace or "/", context=self._context)
        backpressure = Backpressure(node, "fl", self.max_lag_s, self.running) if self.max_lag_s > 0 else None
        executor = SingleThreadedExecutor(context=self._context)
        executor.add_node(node)
        spinner = threading.Thread(target=_spin, args=(executor,), name="demo-drive-spin", daemon=True)
        spinner.start()

        def plan_done(results: list[LegResult], wall_s: float) -> None:
            waited = backpressure.waited_s if backpressure is not None else 0.0
            complete = len(results) == len(self.legs) and all(r.published == r.samples for r in results)
            self.summary = {"complete": complete, "rate": self.rate, "realtime_factor": self.realtime_factor,
                            "max_lag_s": self.max_lag_s, "waited_for_node_s": waited, "wall_s": wall_s,
                            "legs": [asdict(r) for r in results]}
        try:
            drive(node, self.legs, self.rate, self.realtime_factor, self.gap_s, self.tail_s, self.wait_s,
                  self.running, self.internal_rate, on_plan_done=plan_done, backpressure=backpressure)
        except Exception as exc:  # noqa: BLE001 - reported by check_alive() in the demo's thread
            if self.running():
                self.error = f"{type(exc).__name__}: {exc}"
        finally:
            executor.shutdown(timeout_sec=1.0)
            node.destroy_node()
            spinner.join(timeout=2.0)


def _spin(executor) -> None:
    try:
        executor.spin()
    except Exception:  # noqa: BLE001, S110 — the context was shut down while spinning
        pass
