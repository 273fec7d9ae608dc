"""The simulator on ROS 2: node "tyre_sim" publishes what a vehicle sim would.

In its namespace (`--ros-args -r __ns:=/vehicle`), per wheel w in fl, fr, rl, rr:
- `wheels/<w>/state` (sensor_msgs/JointState): `name[i]` channel, `position[i]` value;
- `wheels/<w>/force/reference` (geometry_msgs/WrenchStamped): force (Fx, Fy, Fz), torque
  (Mx, My, Mz), ISO-W, frame_id `wheel_<w>`;
and `/clock` (rosgraph_msgs/Clock), so a node with use_sim_time follows the simulation.

All eight messages of one sample carry the same header stamp, the sample's simulation
time, and are published after the `/clock` message of that time. Pacing follows the wall
clock scaled by the real-time factor (0 = as fast as possible); when the model cannot keep
up, samples go out as fast as it can compute them and the shortfall is reported.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import WrenchStamped
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tyre_node.cdr import joint_state_packer, wrench_stamped_packer
from tyre_node.contract import CLOCK_TOPIC, WHEELS, frame_id, reference_topic, state_topic
from tyre_node.sim.integrator import Sample, Simulator

NODE_NAME = "tyre_sim"


def stamp_of(t: float) -> TimeMsg:
    """builtin_interfaces/Time of a simulation time in seconds (rounded to the nanosecond)."""
    ns = int(round(t * 1e9))
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class SimPublisher:
    """Publishers of one simulator; `publish(sample)` sends one sample of all wheels."""

    def __init__(self, node: Node, channels: Sequence[str], wheels: Sequence[str] = WHEELS,
                 depth: int = 100) -> None:
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self.node = node
        self.wheels = tuple(wheels)
        self.channels = list(channels)
        clock_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.clock = node.create_publisher(Clock, CLOCK_TOPIC, clock_qos)
        self.states = [node.create_publisher(JointState, state_topic(w), qos) for w in self.wheels]
        self.references = [node.create_publisher(WrenchStamped, reference_topic(w), qos) for w in self.wheels]
        self._pack_state = [joint_state_packer(self.channels, frame_id(w)) for w in self.wheels]
        self._pack_reference = [wrench_stamped_packer(frame_id(w)) for w in self.wheels]

    def publish(self, sample: Sample) -> None:
        stamp = stamp_of(sample.t)
        sec, nanosec = stamp.sec, stamp.nanosec
        self.clock.publish(Clock(clock=stamp))
        for i in range(len(self.wheels)):
            # packed straight to CDR (tyre_node.cdr): a quarter of the cost of building and
            # serializing message objects, which matters when the sim shares the CPU with the node
            self.states[i].publish(self._pack_state[i](sec, nanosec, [float(v) for v in sample.states[i]]))
            self.references[i].publish(self._pack_reference[i](sec, nanosec, [float(v) for v in sample.reference[i]]))

    def flush(self, timeout: float = 2.0) -> bool:
        """Wait until reliable subscribers have acknowledged everything sent (before exiting)."""
        deadline = time.monotonic() + timeout
        ok = True
        for p in [self.clock, *self.states, *self.references]:
            left = max(deadline - time.monotonic(), 0.0)
            ok = p.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        return ok

    def subscriber_count(self) -> int:
        """Fewest subscribers over the state topics (0 until every wheel has one)."""
        return min(p.get_subscription_count() for p in self.states)


@dataclass
class RunSummary:
    samples: int
    sim_duration: float
    wall_time: float
    late_samples: int
    interrupted: bool

    @property
    def achieved_factor(self) -> float:
        return self.sim_duration / self.wall_time if self.wall_time > 0 else math.inf

    def text(self, wheels: int = len(WHEELS)) -> str:
        status = "interrupted after" if self.interrupted else "published"
        return (f"tyre sim: {status} {self.samples} samples x {wheels} wheels "
                f"({self.samples * (2 * wheels + 1)} messages incl. /clock), "
                f"{self.sim_duration:.3f} s simulated in {self.wall_time:.3f} s wall "
                f"(x{self.achieved_factor:.2f} real time), {self.late_samples} samples late")


class Pacer:
    """Maps simulation time to wall time by the real-time factor (> 0), from simulation time `t0` now."""

    def __init__(self, factor: float, t0: float = 0.0) -> None:
        self.factor, self.t0, self.wall0 = factor, t0, time.monotonic()

    def wait(self, t: float, period: float) -> bool:
        """Sleep until `t` is due; True if it was already late by more than half a period."""
        delay = self.wall0 + (t - self.t0) / self.factor - time.monotonic()
        if delay > 0:
            time.sleep(delay)
            return False
        return delay < -0.5 * period / self.factor


def wait_for_subscribers(node: Node, pub: SimPublisher, timeout: float, grace: float = 1.0) -> bool:
    """Block until every wheel's state topic has a subscriber, or the timeout passes.

    Then wait up to `grace` seconds more for the reference topics and /clock to match too
    (a subscriber may take states only), so the first samples are not lost to discovery.
    """
    deadline = time.monotonic() + timeout
    while pub.subscriber_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    if pub.subscriber_count() == 0:
        return False
    others = [pub.clock, *pub.references]
    deadline = time.monotonic() + grace
    while any(p.get_subscription_count() == 0 for p in others) and time.monotonic() < deadline:
        time.sleep(0.02)
    return True


def run(sim: Simulator, node: Node, n_samples: int, realtime_factor: float = 1.0,
        wait_subscribers: float = 0.0, on_sample: Callable[[int, Sample], None] | None = None) -> RunSummary:
    """Publish n_samples of `sim` on `node` (rclpy must be initialised), paced by the factor."""
    if not (realtime_factor >= 0 and math.isfinite(realtime_factor)):
        raise ValueError("realtime_factor must be finite and >= 0 (0 = as fast as possible)")
    pub = SimPublisher(node, sim.channels)
    if wait_subscribers > 0 and not wait_for_subscribers(node, pub, wait_subscribers):
        node.get_logger().warning(f"no subscriber on every state topic after {wait_subscribers:.1f} s; "
                                  "publishing anyway")
    late, published, interrupted = 0, 0, False
    wall0 = time.monotonic()
    pacer = Pacer(realtime_factor, sim.time) if realtime_factor > 0 else None
    try:
        for k in range(n_samples):
            if not rclpy.ok():
                interrupted = True
                break
            sample = sim.next_sample()
            if pacer is not None:
                late += pacer.wait(sample.t, 1.0 / sim.rate)
            pub.publish(sample)
            published += 1
            if on_sample is not None:
                on_sample(k, sample)
    except KeyboardInterrupt:
        interrupted = True
    wall = time.monotonic() - wall0
    if rclpy.ok():
        pub.flush()
    return RunSummary(samples=published, sim_duration=published / sim.rate, wall_time=wall,
                      late_samples=late, interrupted=interrupted)
