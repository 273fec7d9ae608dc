"""Node benchmark: cross-process latency from a wheel state's publish to its force/fused output
received, p50/p99, 4 wheels at 100 / 500 / 1000 Hz each, against a bare rclpy echo node
(subscribe JointState + republish a WrenchStamped with the stamp copied, same executor, same
QoS) measured in the same run; the highest per-wheel rate with zero drops; the node's CPU;
recording on vs off.

The driver (this process) publishes the states and subscribes to force/fused only (pacejka and
brush are published by the node with no subscriber here, so the driver does not become the
bottleneck). Latency = receive time - publish time (the stamp carries the publish time).

    python -m bench node             (all)      python -m bench.bench_node echo   (the echo node)
    python -m bench.bench_node startup          (process start to the first served force, cold and warm)
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback
os.environ.setdefault("ROS_DOMAIN_ID", "14")
_TOOLS = str(Path(__file__).resolve().parents[1] / "tools")
if _TOOLS not in sys.path:
    sys.path.insert(0, _TOOLS)  # the load generator: tools/testing/harness.py (test tooling, not the product)

from tyre_node import contract  # noqa: E402 - after the environment and path set-up
from tyre_node.contract import WHEELS  # noqa: E402 - after the environment and path set-up

RATES = (100, 500, 1000)
EXTRA_RATES = (1500, 2000, 3000)
SECONDS = 3.0
DEPTH = 1000


def echo_main() -> int:
    """The floor: a bare rclpy node that republishes each state as a WrenchStamped."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from tyre_node.ros.node import reliable_qos
    from tyre_node.ros.serving import DRAIN_MAX

    rclpy.init()
    node = rclpy.create_node("echo_node")
    qos = reliable_qos(DEPTH)
    keep = []
    for w in WHEELS:
        pub = node.create_publisher(WrenchStamped, contract.force_topic(w, contract.FUSED), qos)
        out = WrenchStamped()
        out.header.frame_id = contract.frame_id(w)

        def echo_one(msg, pub=pub, out=out):
            out.header.stamp = msg.header.stamp
            out.wrench.force.z = msg.position[2] if len(msg.position) > 2 else 0.0
            pub.publish(out)

        slot = len(keep)  # this wheel's index in keep, bound below as a default

        def on_state(msg, echo_one=echo_one, slot=slot):
            # the same batch draining as the tyre node (serving.take_queued), so the floor is fair
            echo_one(msg)
            sub = keep[slot]
            for _ in range(DRAIN_MAX):
                with sub.handle:
                    taken = sub.handle.take_message(JointState, False)
                if taken is None:
                    return
                echo_one(taken[0])
        keep.append(node.create_subscription(JointState, contract.state_topic(w), on_state, qos))
    spin_until_stopped(SingleThreadedExecutor(), node)
    return 0


def spin_until_stopped(executor, node) -> None:
    """Spin `node` on `executor` until Ctrl-C or shutdown, then close it (if it can) and shut rclpy down."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if hasattr(node, "close"):
            node.close()
        node.destroy_node()
        rclpy.try_shutdown()


@dataclass
class RunResult:
    rate: int
    sent: int
    received: int
    p50_ms: float
    p99_ms: float
    cpu_percent: float

    @property
    def drops(self) -> int:
        return self.sent - self.received


class Driver:
    """The shared load generator (`harness.LoadDriver`), with the slip varying per tick, and the
    node's CPU measured over each run."""

    def __init__(self) -> None:
        from testing.harness import LoadDriver
        self.load = LoadDriver(WHEELS, depth=DEPTH)

    def wait_matched(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        node = self.load.node
        while time.monotonic() < deadline:
            if self.load.ready() and all(node.count_publishers(contract.force_topic(w, contract.FUSED, "")) > 0
                                         for w in WHEELS):
                time.sleep(0.5)
                return
            time.sleep(0.05)
        raise TimeoutError("the node under test did not come up")

    def _vary(self, k: int) -> None:
        for i, w in enumerate(WHEELS):
            self.load.positions[w] = (0.1 * ((k % 20) - 10) / 10, 0.02 * (i - 1.5), 4000.0 + 10 * i, 20.0)

    def run(self, rate: int, seconds: float, pid: int) -> RunResult:
        import psutil
        proc = psutil.Process(pid)
        self.load.take_latencies()
        cpu0, t0 = proc.cpu_times(), time.monotonic()
        sent = len(self.load.run_paced(seconds, rate, before_tick=self._vary)) * len(WHEELS)
        lat: list[float] = []
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and len(lat) < sent:
            lat += self.load.take_latencies()
            time.sleep(0.01)
        lat += self.load.take_latencies()
        cpu1, t1 = proc.cpu_times(), time.monotonic()
        busy = (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)
        lat.sort()
        p50 = 1e3 * statistics.median(lat) if lat else float("nan")
        p99 = 1e3 * lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else float("nan")
        elapsed = min(t1 - t0, seconds + 3.0)
        return RunResult(rate, sent, len(lat), p50, p99, 100.0 * busy / max(elapsed, 1e-9))

    def close(self) -> None:
        self.load.close()


def start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def stop(proc: subprocess.Popen) -> None:
    proc.send_signal(2)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def measure(cmd: list[str], rates, driver: Driver, extra_rates=()) -> list[RunResult]:
    """Every rate of `rates`, then `extra_rates` for as long as there are no drops."""
    proc = start(cmd)
    results = []
    try:
        driver.wait_matched()
        driver.run(100, 0.5, proc.pid)  # warm-up
        for rate in rates:
            results.append(driver.run(rate, SECONDS, proc.pid))
        for rate in extra_rates:
            if results[-1].drops:
                break
            results.append(driver.run(rate, SECONDS, proc.pid))
    finally:
        stop(proc)
    time.sleep(0.5)
    return results


def show(label: str, results: list[RunResult]) -> None:
    for r in results:
        print(f"  {label:>10} {len(WHEELS)} x {r.rate:>4} Hz: p50 {r.p50_ms:6.3f} ms  p99 "
              f"{r.p99_ms:6.3f} ms  drops {r.drops:>5}/{r.sent}  cpu {r.cpu_percent:5.1f} %",
              flush=True)


def callback_cost(n: int = 3000) -> tuple[float, float]:
    """In-process cost of one state (parse, physics, fusion, 4 publishes: fused, its std, pacejka,
    brush) vs the echo callback
    (copy the stamp, publish one WrenchStamped): median microseconds over batches of 100."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.context import Context
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from tyre_node.ros.node import TyreNode
    context = Context()
    # the default profile (learned fusion) without recording: it would write into ./bags
    rclpy.init(context=context, args=["bench", "--ros-args", "-r", "__ns:=/bench_cost",
                                      "-p", "record.enabled:=false"])
    node = TyreNode(context=context)
    ctx = node._wheels[0]
    msg = JointState(name=["slip_ratio", "slip_angle", "vertical_load", "longitudinal_speed"],
                     position=[0.05, 0.02, 4000.0, 20.0])
    echo_pub = node.create_publisher(WrenchStamped, "echo_cost", 10)
    echo_out = WrenchStamped()

    def echo(m):
        echo_out.header.stamp = m.header.stamp
        echo_out.wrench.force.z = m.position[2]
        echo_pub.publish(echo_out)

    def per_call(fn) -> float:
        batches = []
        for b in range(n // 100):
            t0 = time.perf_counter()
            for i in range(100):
                msg.header.stamp.nanosec = (b * 100 + i) * 1000
                fn()
            batches.append((time.perf_counter() - t0) / 100 * 1e6)
        return statistics.median(batches)
    try:
        # the node's subscriptions are raw: it is handed the CDR bytes (serialized here, outside
        # the timing, as the rmw does on the publisher's side)
        data = [serialize_message(msg)]

        def node_call():
            node._handle_states([(ctx, data[0])])

        four = [(wheel, data[0]) for wheel in node._wheels]  # one wake-up's batch: a state per wheel

        def node_batch_call():
            node._handle_states(four)
        node_us = per_call(node_call)
        batch_us = per_call(node_batch_call) / len(four)
        echo_us = per_call(lambda: echo(msg))
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return node_us, batch_us, echo_us


def events_main(ros_args: list[str]) -> int:
    """The tyre node served by rclpy's EventsExecutor (rclpy.experimental) instead of its own
    serving loop (`ros/serving.py`): the alternative issue 17 asks to measure side by side."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as `tyre node` does (cli/node.py)
    import rclpy
    from rclpy.experimental import EventsExecutor

    from tyre_node.ros.node import TyreNode
    rclpy.init(args=["tyre_node", "--ros-args", *ros_args])
    node = TyreNode()
    spin_until_stopped(EventsExecutor(), node)
    return 0


def compare_executors(seconds: float = SECONDS) -> None:
    """echo, the node's own serving loop and the node on EventsExecutor at 4 x 1 kHz, one after the
    other in one run (recording off): `python -m bench.bench_node executors`."""
    py = sys.executable
    args = ["-p", f"qos.depth:={DEPTH}", "-p", "record.enabled:=false"]
    driver = Driver()
    try:
        echo = measure([py, "-m", "bench.bench_node", "echo"], (1000,), driver)
        loop = measure([py, "-m", "tyre_node", "node", "--ros-args", *args], (1000,), driver)
        events = measure([py, "-m", "bench.bench_node", "events", *args], (1000,), driver)
        show("echo", echo)
        show("own loop", loop)
        show("events", events)
        for label, r in (("own loop", loop[0]), ("events", events[0])):
            print(f"  {label}: median {r.p50_ms / echo[0].p50_ms:.2f}x echo (goal <= 1.3), drops {r.drops} (goal 0)")
        print(f"  (load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    finally:
        driver.close()


def main() -> None:
    node_us, batch_us, echo_us = callback_cost()
    print(f"in-process cost per state: node {node_us:.1f} us alone, {batch_us:.1f} us in a batch of "
          "4 wheels (parse + MF + brush + learned ensemble fusion + 4 publishes) vs echo callback "
          f"{echo_us:.1f} us (floor, same run)")
    py = sys.executable
    # the default profile (learned fusion); recording off here, on in its own run below
    node_cmd = [py, "-m", "tyre_node", "node", "--ros-args", "-p", f"qos.depth:={DEPTH}"]
    off = ["-p", "record.enabled:=false"]
    echo_cmd = [py, "-m", "bench.bench_node", "echo"]
    driver = Driver()
    try:
        print(f"cross-process latency, state publish -> force/fused received ({SECONDS:.0f} s per "
              "rate; pacejka/brush unsubscribed)")
        echo = measure(echo_cmd, RATES, driver)
        show("echo", echo)
        node = measure(node_cmd + off, RATES, driver, EXTRA_RATES)
        show("tyre_node", node)
        zero = [r.rate for r in node if r.drops == 0]
        print(f"  highest per-wheel rate with zero drops: {max(zero) if zero else 0} Hz "
              f"(tried up to {node[-1].rate} Hz)")
        e, n = echo[-1], next(r for r in node if r.rate == 1000)
        print(f"  at 4 x 1 kHz: median {n.p50_ms / e.p50_ms:.2f}x echo (goal <= 1.3), p99 "
              f"{n.p99_ms / e.p99_ms:.2f}x echo (goal <= 2), drops {n.drops} (goal 0), "
              f"cpu {n.cpu_percent:.0f} % of a core (goal <= 50)")
        with tempfile.TemporaryDirectory() as bags:
            rec = measure(node_cmd + ["-p", "record.enabled:=true", "-p", f"record.dir:={bags}"],
                          (1000,), driver)
        show("recording", rec)
        print(f"  recording on vs off at 4 x 1 kHz: median {rec[0].p50_ms:.3f} vs {n.p50_ms:.3f} ms, "
              f"p99 {rec[0].p99_ms:.3f} vs {n.p99_ms:.3f} ms, cpu {rec[0].cpu_percent:.0f} vs "
              f"{n.cpu_percent:.0f} %")
        print(f"  (load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    finally:
        driver.close()
    show_start_up(start_up())


def start_up(runs: int = 2) -> dict[str, list[float]]:
    """Seconds from `tyre node` process start to the first force/fused received, default profile
    (learned fusion), recording off: with an empty numba cache (the first start on a machine, or after
    an equation module changed: kernel.point is compiled) and with that cache filled. Each run is a
    fresh process with its own NUMBA_CACHE_DIR: `python -m bench.bench_node startup`."""
    from testing.harness import ForceClient, NodeProcess

    times: dict[str, list[float]] = {"cold": [], "warm": []}
    state = {"slip_ratio": 0.03, "slip_angle": 0.02, "vertical_load": 4000.0}
    for _ in range(runs):
        with tempfile.TemporaryDirectory(prefix="bench_numba_") as cache, ForceClient(("fl",)) as client:
            for kind in ("cold", "warm"):
                client.clear()
                env = {**os.environ, "NUMBA_CACHE_DIR": cache}
                t0 = time.monotonic()
                with NodeProcess(["-p", "record.enabled:=false", "-p", "wheels:=[fl]"], env=env) as proc:
                    # publish until answered: the node subscribes only once its models are built
                    stamp = 10**9
                    while client.count("fl", contract.FUSED) == 0:
                        if not proc.alive():
                            raise RuntimeError(f"the node exited:\n{proc.log_text()[-2000:]}")
                        client.publish_state("fl", state, stamp_ns=stamp)
                        stamp += 10**6
                        time.sleep(0.01)
                    times[kind].append(time.monotonic() - t0)
    return times


def show_start_up(times: dict[str, list[float]]) -> None:
    for kind, label in (("cold", "empty numba cache (compiles kernel.point)"), ("warm", "numba cache filled")):
        print(f"  start-up to the first served force, {label}: median {statistics.median(times[kind]):.1f} s "
              f"(runs {', '.join(f'{t:.1f}' for t in times[kind])})")
    print(f"  (load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


if __name__ == "__main__":
    if sys.argv[1:2] == ["startup"]:
        sys.exit(show_start_up(start_up()))
    if sys.argv[1:2] == ["echo"]:
        sys.exit(echo_main())
    if sys.argv[1:2] == ["events"]:
        sys.exit(events_main(sys.argv[2:]))
    if sys.argv[1:2] == ["executors"]:
        sys.exit(compare_executors())
    main()
