"""Drive a tyre node from outside: start it as a child process and talk to it over real DDS.

Test tooling (not the product): used by the node's tests, its benchmark and the fuzz and soak
drivers. `NodeProcess` runs
`python -m tyre_node node --ros-args ...` and stops it with a signal; `ForceClient` is an rclpy
node in this process (own context, own executor thread) that publishes wheel states and
references, collects every output and /diagnostics message, and sets the node's parameters.
`LoadDriver` is the cheap load generator for throughput work (soak, fuzz, faults, benchmark).
"""
from __future__ import annotations

import os
import signal
import struct
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import rclpy
import rclpy.exceptions
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.context import Context
from rclpy.node import Node
from sensor_msgs.msg import JointState

from tyre_node import contract
from tyre_node.cdr import joint_state_packer
from tyre_node.contract import FUSED, MODELS, NODE_NAME, WHEELS
from tyre_node.demo.procs import ChildProcess
from tyre_node.ros.diagnostics import status_values as diagnostics_values
from tyre_node.ros.node import reliable_qos
from tyre_node.ros.remote import ClientNode, RemoteParameters
from tyre_node.ros.serving import take_one


def sets_parameter(ros_args: Sequence[str], name: str) -> bool:
    """Whether `ros_args` set `name` with `-p`/`--param` (params files are not looked into)."""
    args = list(ros_args)
    return any(tok in ("-p", "--param") and i + 1 < len(args) and args[i + 1].startswith(name + ":=")
               for i, tok in enumerate(args))


class NodeProcess(ChildProcess):
    """`python -m tyre_node node --ros-args <ros_args>` as a child process (the package's one
    supervisor, `tyre_node.demo.procs.ChildProcess`); its output goes to a temporary log file
    (`log_text()`). Use as a context manager: the child is always stopped.

    The default profile records (record.enabled is true), into `bags/` of the working
    directory. Unless the caller sets `-p record.dir:=...` itself, the child records into a
    temporary folder of its own instead (`record_dir`, removed on exit), so tests and
    benchmarks never fill the repository's bags/. It is passed last, so it also overrides a
    params file's record.dir."""

    def __init__(self, ros_args: Sequence[str] = (), env: Mapping[str, str] | None = None,
                 cwd: str | Path | None = None) -> None:
        self.ros_args = list(ros_args)
        self._record_tmp: tempfile.TemporaryDirectory | None = None
        self.record_dir: Path | None = None
        if not sets_parameter(self.ros_args, "record.dir"):
            self._record_tmp = tempfile.TemporaryDirectory(prefix="tyre_node_bags_")
            self.record_dir = Path(self._record_tmp.name)
            self.ros_args += ["-p", f"record.dir:={self.record_dir}"]
        log = tempfile.NamedTemporaryFile(prefix="tyre_node_", suffix=".log", delete=False)
        log.close()
        super().__init__("tyre node", [sys.executable, "-m", "tyre_node", "node", "--ros-args", *self.ros_args],
                         Path(log.name), env=env, cwd=None if cwd is None else Path(cwd))

    def stop(self, sig: int = signal.SIGINT, timeout: float = 5.0) -> tuple[int | None, float]:
        """Send `sig` to the node alone (its own handling is under test, and its recorder's writer
        process may still be importing), wait up to `timeout` s: (exit code or None if it hung,
        seconds taken). A child that hangs is killed (its whole process group) so nothing is left
        running."""
        if self.proc is None:
            return None, 0.0
        t0 = time.monotonic()
        code = self.signal_and_wait(sig, timeout, group=False)
        if code is None:
            self.kill()
        return code, time.monotonic() - t0

    def __enter__(self) -> "NodeProcess":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
        self.kill()
        self.cleanup()

    def cleanup(self) -> None:
        """Remove the log and the harness's own record folder (never a caller's record.dir)."""
        self.kill()
        try:
            os.unlink(self.log_path)
        except OSError:
            pass
        if self._record_tmp is not None:
            self._record_tmp.cleanup()


def wait_for_count(count: Callable[[], int], target: int, alive: Callable[[], bool],
                   stall_s: float = 8.0, timeout_s: float | None = None) -> None:
    """Until count() >= target, count() has not grown for `stall_s`, `timeout_s` is over or alive()
    turns false. A stall longer than Fast DDS's 3 s heartbeat period means the reliable protocol has
    already resent whatever was lost on the way, so waiting longer would not bring more."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    last, since = -1, time.monotonic()
    while alive() and (deadline is None or time.monotonic() < deadline):
        now = count()
        if now >= target:
            return
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since > stall_s:
            return
        time.sleep(0.1)


def run_paced(tick: Callable[[int], None], seconds: float, rate_hz: float,
              stop: Callable[[], bool] | None = None) -> int:
    """Call tick(0), tick(1), ... at `rate_hz` for `seconds` or until stop(); when late, the missed
    ticks are caught up in a burst (so the count matches the rate). Returns the number of ticks."""
    period = 1.0 / rate_hz
    start = time.monotonic()
    i = 0
    while True:
        now = time.monotonic()
        if now - start >= seconds or (stop is not None and stop()):
            return i
        due = int((now - start) / period) + 1
        while i < due:
            tick(i)
            i += 1
        time.sleep(max(0.0, start + i * period - time.monotonic()))


LOAD_CHANNELS: tuple[str, ...] = ("slip_ratio", "slip_angle", "vertical_load", "longitudinal_speed")
LOAD_POSITIONS: tuple[float, ...] = (0.03, 0.02, 4000.0, 16.7)
POLL_S = 0.0005  # LoadDriver: how often arrived outputs are taken (adds at most this to latencies)
_STAMP = struct.Struct("<iI")  # header.stamp (sec, nanosec) of a stamped message's CDR bytes


class LoadDriver:
    """A load generator for the node, light enough to leave it the CPU: states go out as CDR
    packed directly (`cdr.joint_state_packer`, stamp = wall-clock publish time unless given) and
    force/fused comes back on raw subscriptions taken by a polling thread, so only the stamp
    is read. Its own rclpy context. Used by the soak, the fuzzer, the fault
    tests and the node benchmark. `latencies` are receive time - stamp, in seconds."""

    def __init__(self, wheels: Sequence[str] = WHEELS, namespace: str = "", depth: int = 1000,
                 outputs: bool = True, keep_answers: bool = False,
                 channels: Sequence[str] = LOAD_CHANNELS) -> None:
        self.wheels = list(wheels)
        self.ns = namespace.rstrip("/")
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(f"load_driver_{os.getpid()}_{id(self) % 10000}", context=self.context)
        qos = reliable_qos(depth)
        self.lock = threading.Lock()
        self.pubs = {w: self.node.create_publisher(JointState, contract.state_topic(w, self.ns), qos)
                     for w in self.wheels}
        self.pack = joint_state_packer(channels)
        self.positions = {w: LOAD_POSITIONS for w in self.wheels}
        self.latencies: list[float] = []
        self.received = {w: 0 for w in self.wheels}
        self.keep_answers = keep_answers
        self.answers: dict[str, list[tuple[int, int]]] = {w: [] for w in self.wheels}  # (stamp, receive) ns
        self.diagnostics: list[DiagnosticArray] = []
        self._polled: list[tuple[Any, Callable[[Any], None], bool]] = []  # (subscription, callback, raw)
        self.subscribe(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._on_diag, reliable_qos(100))
        if outputs:
            for w in self.wheels:
                self.subscribe(WrenchStamped, contract.force_topic(w, FUSED, self.ns),
                               lambda data, w=w: self._on_out(w, data), qos, raw=True)
        self._outputs = [sub for sub, _, _ in self._polled[1:]]  # the force/fused readers
        self._running = True
        self._thread = threading.Thread(target=self._poll, name="load-driver", daemon=True)
        self._thread.start()

    def subscribe(self, msg_type: Any, topic: str, callback: Callable[[Any], None], qos,
                  raw: bool = False) -> None:
        """Another subscription served by the polling thread (message objects, or bytes if raw)."""
        sub = self.node.create_subscription(msg_type, topic, lambda _: None, qos, raw=raw)
        self._polled.append((sub, callback, raw))

    def _poll(self) -> None:
        """Take what has arrived every POLL_S, without an executor: rclpy's wait-set round per
        message would cost this process more CPU than the node under test gets."""
        try:
            while self._running:
                for sub, callback, raw in list(self._polled):
                    while (taken := take_one(sub, raw)) is not None:
                        callback(taken)
                time.sleep(POLL_S)
        except (rclpy.exceptions.InvalidHandle, RuntimeError):  # closed under the thread
            pass

    def _on_out(self, wheel: str, data: bytes) -> None:
        now = time.time_ns()
        sec, nanosec = _STAMP.unpack_from(data, 4)  # header.stamp follows the 4-byte encapsulation
        stamp = sec * 1_000_000_000 + nanosec
        with self.lock:
            self.received[wheel] += 1
            self.latencies.append((now - stamp) * 1e-9)
            if self.keep_answers:
                self.answers[wheel].append((stamp, now))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self.lock:
            self.diagnostics.append(msg)

    def ready(self) -> bool:
        """Both directions this side can see are matched: the node's readers of our states, and
        our readers of every output publisher of the node (when outputs are collected)."""
        return all(p.get_subscription_count() > 0 for p in self.pubs.values()) and \
            all(sub.get_publisher_count() > 0 for sub in self._outputs)

    def wait_ready(self, timeout: float = 30.0, alive: Callable[[], bool] = lambda: True) -> None:
        deadline = time.monotonic() + timeout
        while not self.ready():
            if not alive():
                raise RuntimeError("the node exited before it subscribed")
            if time.monotonic() > deadline:
                raise TimeoutError("the node did not subscribe to the state topics")
            time.sleep(0.05)
        # The one match this side cannot see, the node's writers matching our readers, follows
        # ours within a discovery round; an output published before it would be lost (volatile).
        time.sleep(0.2)

    def publish_tick(self, stamp_ns: int | None = None, wheels: Sequence[str] | None = None) -> int:
        """One state per wheel (values from `positions[wheel]`); returns the stamp (default: now)."""
        stamp_ns = time.time_ns() if stamp_ns is None else stamp_ns
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        for w in (wheels or self.wheels):
            self.pubs[w].publish(self.pack(sec, nanosec, self.positions[w]))
        return stamp_ns

    def run_paced(self, seconds: float, rate_hz: float = 1000.0, stop: Callable[[], bool] | None = None,
                  wheels: Sequence[str] | None = None,
                  before_tick: Callable[[int], None] | None = None) -> list[int]:
        """Publish ticks at `rate_hz` for `seconds` (see `run_paced`); the stamps.
        `before_tick(i)` may set `positions` for tick i."""
        stamps: list[int] = []

        def tick(i: int) -> None:
            if before_tick is not None:
                before_tick(i)
            stamps.append(self.publish_tick(wheels=wheels))
        run_paced(tick, seconds, rate_hz, stop)
        return stamps

    def take_latencies(self) -> list[float]:
        with self.lock:
            out, self.latencies = self.latencies, []
        return out

    def total_received(self) -> int:
        with self.lock:
            return sum(self.received.values())

    def latest_diagnostics(self, after_ns: int = 0, timeout_s: float = 0.0) -> DiagnosticArray | None:
        """The newest /diagnostics report stamped after `after_ns` (ROS time of the node). With a
        timeout, wait for one that long (reports lag on a busy machine) and raise TimeoutError
        without one; without, None."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self.lock:
                for msg in reversed(self.diagnostics):
                    if msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec > after_ns:
                        return msg
            if time.monotonic() >= deadline:
                if timeout_s > 0.0:
                    raise TimeoutError(f"no /diagnostics report within {timeout_s} s")
                return None
            time.sleep(0.05)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@dataclass(frozen=True, slots=True)
class Received:
    stamp_ns: int
    values: tuple[float, float, float, float, float, float]
    frame_id: str
    recv_ns: int


def wrench_values(msg: WrenchStamped) -> tuple[float, float, float, float, float, float]:
    f, t = msg.wrench.force, msg.wrench.torque
    return (f.x, f.y, f.z, t.x, t.y, t.z)


def ns_to_stamp(stamp_ns: int):
    from builtin_interfaces.msg import Time
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


class ForceClient:
    """The other side of the topic contract, in its own rclpy context and executor thread."""

    def __init__(self, wheels: Sequence[str] = WHEELS, namespace: str = "",
                 depth: int = 1000, node_name: str = NODE_NAME,
                 on_output: Callable[[str, str, WrenchStamped], None] | None = None,
                 outputs: Sequence[str] = MODELS) -> None:
        """`outputs`: the `force/<output>` topics subscribed (add "fused_std" for the learned
        fusion's standard deviation)."""
        self.wheels = list(wheels)
        self.outputs = tuple(outputs)
        self.ns = namespace.rstrip("/")
        self.target = f"{self.ns}/{node_name}"
        self._client = ClientNode(f"tyre_client_{os.getpid()}_{id(self) % 10000}")
        self.node, self.context = self._client.node, self._client.context
        qos = reliable_qos(depth)
        self.lock = threading.Lock()
        self.received: dict[tuple[str, str], list[Received]] = {
            (w, m): [] for w in self.wheels for m in self.outputs}
        self.diagnostics: list[DiagnosticArray] = []
        self._on_output = on_output
        self.state_pubs = {w: self.node.create_publisher(
            JointState, contract.state_topic(w, self.ns), qos) for w in self.wheels}
        self.reference_pubs = {w: self.node.create_publisher(
            WrenchStamped, contract.reference_topic(w, self.ns), qos) for w in self.wheels}
        self._subs = [self.node.create_subscription(
            WrenchStamped, contract.force_topic(w, m, self.ns),
            lambda msg, w=w, m=m: self._on_wrench(w, m, msg), qos)
            for w in self.wheels for m in self.outputs]
        self._subs.append(self.node.create_subscription(
            DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._on_diagnostics, reliable_qos(100)))
        self.parameters = RemoteParameters(self.node, self.target)
        self._client.spin("force-client")

    def _on_wrench(self, wheel: str, model: str, msg: WrenchStamped) -> None:
        rec = Received(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                       wrench_values(msg), msg.header.frame_id, time.monotonic_ns())
        with self.lock:
            self.received[(wheel, model)].append(rec)
        if self._on_output is not None:
            self._on_output(wheel, model, msg)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        with self.lock:
            self.diagnostics.append(msg)

    # ------------------------------------------------------------------ publishing
    def publish_state(self, wheel: str, channels: Mapping[str, float] | None = None,
                      stamp_ns: int = 0, names: Sequence[str] | None = None,
                      positions: Sequence[float] | None = None) -> None:
        msg = JointState()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        if channels is not None:
            msg.name = list(channels.keys())
            msg.position = [float(v) for v in channels.values()]
        else:
            msg.name = list(names or [])
            msg.position = [float(v) for v in (positions or [])]
        self.state_pubs[wheel].publish(msg)

    def publish_reference(self, wheel: str, stamp_ns: int, values: Sequence[float]) -> None:
        msg = WrenchStamped()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        f, t = msg.wrench.force, msg.wrench.torque
        f.x, f.y, f.z, t.x, t.y, t.z = (float(v) for v in values)
        self.reference_pubs[wheel].publish(msg)

    # ------------------------------------------------------------------ waiting
    def wait_for_node(self, timeout: float = 20.0, proc: NodeProcess | None = None) -> None:
        """Until every state topic has the node subscribed and every output is matched."""
        def ready() -> bool:
            # both directions matched: the node takes our states and its outputs reach our
            # subscriptions (an output published before that is lost: volatile durability)
            return all(p.get_subscription_count() > 0 for p in self.state_pubs.values()) and \
                all(s.get_publisher_count() > 0 for s in self._subs[:-1]) and \
                self.parameters.ready()
        self.wait_until(ready, timeout, proc, what="the node to come up")
        # The one match this side cannot see, the node's writers matching our readers, follows
        # ours within a discovery round; an output published before it would be lost (volatile).
        time.sleep(0.2)

    def wait_until(self, predicate: Callable[[], bool], timeout: float,
                   proc: NodeProcess | None = None, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if proc is not None and not proc.alive():
                raise RuntimeError(f"node exited ({proc.proc.returncode}) while waiting for {what}:"
                                   f"\n{proc.log_text()}")
            if time.monotonic() > deadline:
                log = proc.log_text() if proc is not None else ""
                raise TimeoutError(f"timed out after {timeout} s waiting for {what}\n{log}")
            time.sleep(0.01)

    def count(self, wheel: str, model: str) -> int:
        with self.lock:
            return len(self.received[(wheel, model)])

    def total_outputs(self) -> int:
        with self.lock:
            return sum(len(v) for v in self.received.values())

    def snapshot(self) -> dict[tuple[str, str], list[Received]]:
        with self.lock:
            return {k: list(v) for k, v in self.received.items()}

    def clear(self) -> None:
        with self.lock:
            for v in self.received.values():
                v.clear()
            self.diagnostics.clear()

    def latest_diagnostics(self, after_ns: int = 0, timeout: float = 5.0) -> DiagnosticArray:
        """The first /diagnostics message stamped after `after_ns` (ROS time of the node)."""
        def newest() -> DiagnosticArray | None:
            with self.lock:
                for msg in reversed(self.diagnostics):
                    if msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec > after_ns:
                        return msg
            return None
        self.wait_until(lambda: newest() is not None, timeout, what="/diagnostics")
        return newest()

    def wait_for_diagnostics(self, predicate: Callable[[dict[str, dict[str, str]]], bool], timeout: float,
                             proc: NodeProcess | None = None, what: str = "/diagnostics") -> DiagnosticArray:
        """The first /diagnostics message whose {status: {key: value}} satisfies `predicate`: wait on
        what the node reports instead of sleeping and hoping it has counted everything."""
        seen = 0
        found: list[DiagnosticArray] = []

        def check() -> bool:
            nonlocal seen
            with self.lock:
                new, seen = self.diagnostics[seen:], len(self.diagnostics)
            found.extend(m for m in new if predicate(diagnostics_values(m)))
            return bool(found)
        self.wait_until(check, timeout, proc, what=what)
        return found[0]

    # ------------------------------------------------------------------ parameters
    def set_parameters(self, values: Mapping[str, Any], atomic: bool = True,
                       timeout: float = 10.0) -> list:
        """Set the node's parameters; returns the list of SetParametersResult. `atomic` uses
        SetParametersAtomically (all or nothing, one result); otherwise SetParameters (one call
        of the node's validation per parameter, one result each)."""
        return self.parameters.set(list(values.items()), atomic=atomic, timeout=timeout)

    def get_parameters(self, names: Sequence[str], timeout: float = 10.0) -> dict[str, Any]:
        return self.parameters.get(names, timeout)

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> "ForceClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


__all__ = ["NodeProcess", "sets_parameter", "ForceClient", "Received", "diagnostics_values", "wrench_values",
           "ns_to_stamp"]
