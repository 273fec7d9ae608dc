"""The demo's driver: the embedded simulator running a plan of manoeuvres back to back on ROS 2, on a
thread of the demo with a client node of its own (`DriveRun`).

It publishes what `tyre sim` publishes (`sim.publisher.SimPublisher`); the live summary reads the
body signals of the latest sample from `vehicle_state()` (the same process: no topic needed).
Simulation time runs on across the legs: leg k starts `GAP_S` after leg k-1 ended, so every stamp of
a recording is unique (the trainer pairs states with references by stamp), and the gap (longer than
the node's `transient.max_gap`) restarts the node's transient slip state where the vehicle is reset.
After the plan `/clock` ticks on until `stop()`, so the node's /diagnostics (on sim time) go on
until it has caught up with every sample. `summary` is set as soon as the plan is published.

A real vehicle sim does not wait for anyone; this one does, so that on a loaded machine the node's
reliable queues never overflow and the recording stays complete: before a sample of time t goes out,
the node's latest `force/fused` stamp must be >= t - MAX_LAG_S.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any, Sequence

from tyre_node import contract

PUBLISHER_DEPTH = 1000   # reliable keep-last history: a subscriber may fall this far behind (5 s at 200 Hz)
TICK_HZ = 50.0           # /clock rate during gaps and the tail
GAP_S = 1.0              # simulated seconds between legs
WAIT_S = 30.0            # for the node to subscribe to every wheel's topics
MAX_LAG_S = 0.5          # sim seconds the driver may run ahead of the node's outputs
STALL_S = 20.0           # the node's outputs standing still this long (wall) fail the drive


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


@dataclass(frozen=True)
class Schedule:
    """Where a leg sits on the simulation time axis."""
    leg: Leg
    start_s: float
    samples: int

    def end_s(self, rate: float) -> float:
        return self.start_s + self.samples / rate


def schedule(legs: Sequence[Leg], rate: float, gap_s: float = GAP_S) -> list[Schedule]:
    """Start time and sample count of each leg; starts are whole multiples of 1/rate."""
    from tyre_node.sim.maneuvers import make_maneuver
    out, t = [], 0.0
    for leg in legs:
        duration = make_maneuver(leg.maneuver).default_duration if leg.duration is None else leg.duration
        n = max(1, int(round(duration * rate)))
        out.append(Schedule(leg, t, n))
        t = round((t + n / rate + gap_s) * rate) / rate
    return out


@dataclass
class LegResult:
    label: str
    start_s: float
    samples: int
    published: int
    late: int


class DriveRun:
    """The plan driven on a thread of this process (`start()`), on a client node in an rclpy context
    of its own, so it shares nothing with the demo's monitor. `stop()` ends the /clock tail (or an
    unfinished plan) and shuts the context down."""

    def __init__(self, legs: Sequence[Leg], rate: float, realtime_factor: float, namespace: str) -> None:
        if not (rate > 0 and realtime_factor > 0):
            raise ValueError("the rate and the real-time factor must be > 0")
        self.plan = schedule(legs, rate)  # ValueError / KeyError for a bad leg, before ROS starts
        self.rate, self.realtime_factor, self.namespace = rate, realtime_factor, namespace
        self.summary: dict | None = None
        self.node_s, self.waited_s = -math.inf, 0.0   # the node's latest output stamp; wall s waited for it
        self._latest: tuple[int, float, Any] | None = None  # (leg, t, vehicle signals) of the latest sample
        self.error: str | None = None
        self._stop = threading.Event()
        self._client = None
        self._thread: threading.Thread | None = None

    def start(self) -> "DriveRun":
        from tyre_node.ros.remote import ClientNode
        self._client = ClientNode("tyre_demo_drive", namespace=self.namespace)
        self._client.spin("demo-drive-spin")
        thread = threading.Thread(target=self._run, name="demo-drive", daemon=True)
        # A SIGTERM can land inside Thread.start() (the demo's handler raises KeyboardInterrupt there):
        # `_thread` is set only once it started, so `stop()` never joins a thread that never started
        # (RuntimeError, exit 1 instead of the interrupted demo's 130); one that did start ends on `_stop`.
        # ClientNode.spin() does the same for its executor's thread.
        thread.start()
        self._thread = thread
        return self

    def running(self) -> bool:
        return not self._stop.is_set() and self._client is not None and self._client.context.ok()

    def vehicle_state(self) -> dict[str, float]:
        """`t`, `leg` and the body signals (`sim.integrator.VEHICLE_SIGNALS`) of the latest sample
        published; empty before the first."""
        from tyre_node.sim.integrator import VEHICLE_SIGNALS
        if self._latest is None:
            return {}
        leg, t, vehicle = self._latest
        return {"t": float(t), "leg": leg, **dict(zip(VEHICLE_SIGNALS, map(float, vehicle), strict=True))}

    def check_alive(self) -> None:
        """ChildFailed with the reason if the driver ended before publishing its plan."""
        from tyre_node.demo.procs import ChildFailed

        if self.error is not None:
            raise ChildFailed(f"the simulator driver failed: {self.error}")
        if self._thread is not None and not self._thread.is_alive() and self.summary is None:
            raise ChildFailed("the simulator driver ended before its plan was published")

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout)
        if self._client is not None:
            self._client.close()

    def _run(self) -> None:
        try:
            self._drive()
        except Exception as exc:  # noqa: BLE001 - reported by check_alive() in the demo's thread
            if self.running():
                self.error = f"{type(exc).__name__}: {exc}"

    def _drive(self) -> None:
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from tyre_node.sim.integrator import Simulator
        from tyre_node.sim.maneuvers import make_maneuver
        from tyre_node.sim.publisher import Pacer, SimPublisher, wait_for_subscribers

        node, rate = self._client.node, self.rate
        node.create_subscription(WrenchStamped, contract.force_topic("fl", contract.FUSED), self._on_output,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        sims = [Simulator(make_maneuver(p.leg.maneuver), seed=p.leg.seed, rate=rate, road_name=p.leg.road,
                          start_time=p.start_s) for p in self.plan]
        pub = SimPublisher(node, sims[0].channels, depth=PUBLISHER_DEPTH)
        deadline = time.monotonic() + WAIT_S
        while not wait_for_subscribers(node, pub, 0.5):   # in slices: stop() must not wait for it
            if time.monotonic() > deadline or not self.running():
                raise RuntimeError(f"the node did not subscribe to every wheel's state topic within {WAIT_S:.0f} s")
        time.sleep(0.2)  # the reverse direction (the node's readers seeing us) settles too
        pacer, results = Pacer(self.realtime_factor), []
        for i, (item, sim) in enumerate(zip(self.plan, sims, strict=True)):
            result = LegResult(item.leg.label, item.start_s, item.samples, 0, 0)
            results.append(result)
            node.get_logger().info(f"leg {i + 1}/{len(self.plan)}: {item.leg.label} seed {item.leg.seed}, "
                                   f"{item.samples} samples from t = {item.start_s:.2f} s")
            if i > 0:  # /clock through the gap, so the node's sim-time timers keep running
                self._tick(pub, pacer, self.plan[i - 1].end_s(rate), item.start_s)
            for _ in range(item.samples):
                if not self.running():
                    return
                sample = sim.next_sample()
                self._wait_for_node(sample.t, item.start_s)
                result.late += pacer.wait(sample.t, 1.0 / rate)
                pub.publish(sample)
                result.published += 1
                self._latest = (i, sample.t, sample.vehicle)  # a fresh array per sample
        pub.flush(timeout=5.0)
        self.summary = {"complete": all(r.published == r.samples for r in results), "rate": rate,
                        "realtime_factor": self.realtime_factor, "max_lag_s": MAX_LAG_S,
                        "waited_for_node_s": self.waited_s,
                        "wall_s": time.monotonic() - pacer.wall0, "legs": [asdict(r) for r in results]}
        self._tick(pub, pacer, self.plan[-1].end_s(rate), math.inf)

    def _on_output(self, msg) -> None:
        self.node_s = max(self.node_s, msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)

    def _wait_for_node(self, t: float, leg_start_s: float) -> None:
        """Block until the node's outputs reach t - MAX_LAG_S (nothing is required in a leg's first
        MAX_LAG_S: the outputs of the previous leg are all older than the gap)."""
        need = t - MAX_LAG_S
        if need < leg_start_s or self.node_s >= need:
            return
        start = time.monotonic()
        while self.node_s < need and self.running():
            if time.monotonic() - start > STALL_S:
                raise RuntimeError(f"the node's outputs stalled at t = {self.node_s:.3f} s "
                                   f"(the driver is at t = {t:.3f} s) for {STALL_S:.0f} s")
            time.sleep(0.0005)
        self.waited_s += time.monotonic() - start

    def _tick(self, pub, pacer: Any, t_from: float, t_to: float) -> None:
        """/clock at TICK_HZ from t_from (exclusive) while before t_to and running."""
        from rosgraph_msgs.msg import Clock

        from tyre_node.sim.publisher import stamp_of
        k = 1
        while self.running() and (t := t_from + k / TICK_HZ) < t_to:
            pacer.wait(t, 1.0 / TICK_HZ)
            pub.clock.publish(Clock(clock=stamp_of(t)))
            k += 1
