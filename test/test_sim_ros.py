"""`tyre sim` over real DDS: the published topics follow the topic contract of docs/DESIGN.md.

A real `tyre sim` process publishes into a namespace of its own; this test subscribes with a
real rclpy node (its own context, use_sim_time on) and checks message types, channel names,
frame ids, identical stamps across the four wheels and between state and reference, the
sample times k/rate, /clock, pacing against the real-time factor, and that the values equal
the offline `simulate()` of the same arguments bit for bit. Also `tyre sim --list` and the
error path of the command line.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"   # DDS never leaves loopback
os.environ.setdefault("ROS_DOMAIN_ID", "15")
os.environ.setdefault("AMENT_PREFIX_PATH", str(Path(sys.executable).parents[1]))

import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tyre_node.sim import MANEUVERS, simulate

TYRE = [sys.executable, "-m", "tyre_node.cli.main"]
WHEELS = ("fl", "fr", "rl", "rr")
CHANNELS = ["slip_ratio", "slip_angle", "vertical_load", "inclination_angle", "longitudinal_speed",
            "road_friction", "angular_speed", "pressure"]
RATE, DURATION, FACTOR, SEED = 50.0, 1.0, 4.0, 5
N = int(DURATION * RATE)


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class Collector:
    """A real rclpy node in its own context that records everything the simulator sends."""

    def __init__(self, namespace: str) -> None:
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("sim_contract_probe", context=self.context,
                                      parameter_overrides=[Parameter("use_sim_time", value=True)])
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.messages: dict[str, list] = {}
        self.topics = {f"{namespace}/wheels/{w}/state": JointState for w in WHEELS}
        self.topics |= {f"{namespace}/wheels/{w}/force/reference": WrenchStamped for w in WHEELS}
        self.topics["/clock"] = Clock
        for topic, msg_type in self.topics.items():
            self.messages[topic] = []
            self.node.create_subscription(msg_type, topic, self._keeper(topic), qos)
        self.graph_types: dict[str, list[str]] = {}
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.running = True
        self.thread.start()

    def _keeper(self, topic):
        def keep(msg) -> None:
            with self.lock:
                self.messages[topic].append(msg)
                if not self.graph_types:
                    self.graph_types = dict(self.node.get_topic_names_and_types())
        return keep

    def _spin(self) -> None:
        while self.running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.messages[topic])

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture(scope="module")
def published():
    namespace = f"/h5_sim_test_{os.getpid()}"
    probe = Collector(namespace)
    cmd = [*TYRE, "sim", "--maneuver", "step_steer", "--duration", str(DURATION), "--rate", str(RATE),
           "--seed", str(SEED), "--realtime-factor", str(FACTOR), "-p", "t_step=0.3",
           "--wait-for-subscribers", "20", "--quiet", "--ros-args", "-r", f"__ns:={namespace}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=60)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(probe.count(t) < N for t in probe.topics):
            time.sleep(0.05)
        with probe.lock:
            messages = {t: list(m) for t, m in probe.messages.items()}
            graph = dict(probe.graph_types)
        sim_now = probe.node.get_clock().now().nanoseconds
        yield {"namespace": namespace, "rc": proc.returncode, "stdout": out, "stderr": err,
               "messages": messages, "graph": graph, "sim_now": sim_now}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        probe.close()


def test_the_run_completes_and_reports(published):
    assert published["rc"] == 0, published["stderr"]
    assert f"published {N} samples x 4 wheels" in published["stdout"]
    assert "Traceback" not in published["stderr"]


def test_every_topic_gets_every_sample_with_the_contract_types(published):
    ns, msgs, graph = published["namespace"], published["messages"], published["graph"]
    for w in WHEELS:
        assert len(msgs[f"{ns}/wheels/{w}/state"]) == N
        assert len(msgs[f"{ns}/wheels/{w}/force/reference"]) == N
        assert graph[f"{ns}/wheels/{w}/state"] == ["sensor_msgs/msg/JointState"]
        assert graph[f"{ns}/wheels/{w}/force/reference"] == ["geometry_msgs/msg/WrenchStamped"]
    assert graph["/clock"] == ["rosgraph_msgs/msg/Clock"]


def test_state_records_are_named_channels_in_the_wheel_frame(published):
    ns, msgs = published["namespace"], published["messages"]
    for w in WHEELS:
        for msg in msgs[f"{ns}/wheels/{w}/state"]:
            assert list(msg.name) == CHANNELS
            assert len(msg.position) == len(msg.name)
            assert len(msg.velocity) == 0 and len(msg.effort) == 0
            assert msg.header.frame_id == f"wheel_{w}"
        for msg in msgs[f"{ns}/wheels/{w}/force/reference"]:
            assert msg.header.frame_id == f"wheel_{w}"


def test_stamps_identical_across_wheels_and_state_reference_and_on_the_sample_grid(published):
    ns, msgs = published["namespace"], published["messages"]
    expected = [round(k / RATE * 1e9) for k in range(N)]
    for w in WHEELS:
        assert [stamp_ns(m) for m in msgs[f"{ns}/wheels/{w}/state"]] == expected
        assert [stamp_ns(m) for m in msgs[f"{ns}/wheels/{w}/force/reference"]] == expected


def test_clock_carries_the_sample_times_and_drives_use_sim_time(published):
    clock = [m.clock.sec * 1_000_000_000 + m.clock.nanosec for m in published["messages"]["/clock"]]
    assert clock == [round(k / RATE * 1e9) for k in range(N)]
    assert published["sim_now"] == clock[-1]       # a use_sim_time node follows the simulator


def test_published_values_equal_the_offline_simulation_bit_for_bit(published):
    ns, msgs = published["namespace"], published["messages"]
    run = simulate("step_steer", duration=DURATION, rate=RATE, seed=SEED, params={"t_step": 0.3})
    for i, w in enumerate(WHEELS):
        states = np.array([list(m.position) for m in msgs[f"{ns}/wheels/{w}/state"]])
        np.testing.assert_array_equal(states, run.states[:, i, :])
        wrench = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z,
                            m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z]
                           for m in msgs[f"{ns}/wheels/{w}/force/reference"]])
        np.testing.assert_array_equal(wrench, run.reference[:, i, :])
    # the step steer really turned left: front Fy > 0 at the end
    assert msgs[f"{ns}/wheels/fl/force/reference"][-1].wrench.force.y > 500


def test_pacing_follows_the_realtime_factor(published):
    wall = float(published["stdout"].split(" simulated in ")[1].split(" s wall")[0])
    assert wall >= (N - 1) / RATE / FACTOR * 0.999      # never faster than asked
    assert wall < 10 * DURATION                          # and not stalled


def test_list_prints_one_line_per_maneuver():
    out = subprocess.run([*TYRE, "sim", "--list"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert [line.split()[0] for line in lines] == list(MANEUVERS)
    assert all(len(line.split()) > 3 for line in lines)


@pytest.mark.parametrize("args, message", [
    (["--maneuver", "drift"], "unknown manoeuvre"),
    (["--road", "gravel"], "unknown road"),
    (["-p", "radius"], "KEY=VALUE"),
    (["--rate", "-5"], "--rate"),
    (["--plant-tir", "/nonexistent.tir"], "cannot read"),
])
def test_user_errors_exit_nonzero_without_traceback(args, message):
    out = subprocess.run([*TYRE, "sim", *args], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert message in out.stderr and "Traceback" not in out.stderr
