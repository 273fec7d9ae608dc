"""The sweep stage of `tyre demo`: a scripted slip sweep on every wheel of the running node over
real DDS, published from the demo's monitor node (in the node's namespace); the three forces per
wheel come back as a table."""
from __future__ import annotations

import math
import time
from typing import Any, Sequence

from tyre_node import contract
from tyre_node.contract import MODELS, WHEELS

WHEEL_LOADS = {"fl": 4200.0, "fr": 4200.0, "rl": 3600.0, "rr": 3600.0}  # N, a front-heavy car
SLIP_RATIOS = (-0.3, -0.1, -0.03, 0.0, 0.03, 0.1, 0.3)
SLIP_ANGLES_DEG = (-8.0, -3.0, -1.0, 1.0, 3.0, 8.0)


def sweep_points() -> list[dict[str, float]]:
    """Pure longitudinal slip, then pure side slip (steady: each state stands on its own)."""
    points = [{"slip_ratio": k, "slip_angle": 0.0} for k in SLIP_RATIOS]
    points += [{"slip_ratio": 0.0, "slip_angle": math.radians(a)} for a in SLIP_ANGLES_DEG]
    return points


def run_sweep(monitor: Any, node_process: Any, wheels: Sequence[str] = WHEELS,
              timeout_s: float = 30.0) -> list[dict[str, float | str]]:
    """Publish the sweep on `monitor.node` to the tyre node running as `node_process` and return one
    row per (wheel, point): inputs and Fx, Fy, Mz of each model. ChildFailed if the node does not
    answer within `timeout_s` or exits."""
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from tyre_node.demo.procs import wait_until

    node, points = monitor.node, sweep_points()
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    received: dict[tuple[str, str], dict[int, tuple[float, ...]]] = {(w, m): {} for w in wheels for m in MODELS}

    def on_output(msg: Any, key: tuple[str, str]) -> None:
        f, t = msg.wrench.force, msg.wrench.torque
        received[key][msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = \
            (f.x, f.y, f.z, t.x, t.y, t.z)

    pubs = {w: node.create_publisher(JointState, contract.state_topic(w), qos) for w in wheels}
    subs = [node.create_subscription(WrenchStamped, contract.force_topic(w, m),
                                     lambda msg, k=(w, m): on_output(msg, k), qos) for w in wheels for m in MODELS]
    try:
        wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                   and all(s.get_publisher_count() > 0 for s in subs), timeout_s,
                   "the tyre node's sweep topics", [node_process])
        time.sleep(0.2)  # the reverse direction (the node's writers seeing our readers) settles too
        for w in wheels:
            for k, point in enumerate(points):
                msg = JointState(name=[*point, "vertical_load"],
                                 position=[*point.values(), WHEEL_LOADS.get(w, 4000.0)])
                msg.header.stamp.sec = k + 1
                pubs[w].publish(msg)
        wait_until(lambda: all(len(r) >= len(points) for r in received.values()), timeout_s,
                   "the sweep's outputs", [node_process])
    finally:
        for pub in pubs.values():
            node.destroy_publisher(pub)
        for sub in subs:
            node.destroy_subscription(sub)
    return _rows(wheels, points, received)


def _rows(wheels, points, received) -> list[dict[str, float | str]]:
    rows = []
    for w in wheels:
        by_stamp = {m: received[(w, m)] for m in MODELS}
        for k, p in enumerate(points):
            stamp = (k + 1) * 1_000_000_000
            row: dict[str, float | str] = {"wheel": w, "kappa": p["slip_ratio"],
                                           "alpha_deg": math.degrees(p["slip_angle"]),
                                           "Fz": WHEEL_LOADS.get(w, 4000.0)}
            for m, values in by_stamp.items():
                fx, fy, _, _, _, mz = (v + 0.0 for v in values[stamp])  # no "-0" in the table
                row[f"{m}_Fx"], row[f"{m}_Fy"], row[f"{m}_Mz"] = fx, fy, mz
            rows.append(row)
    return rows


def format_table(rows: list[dict[str, float | str]], fusion_method: str) -> str:
    from tyre_node.demo.report import table
    header = ["wheel", "kappa", "alpha", "Fz", *(f"{m} {c}" for m in MODELS for c in ("Fx", "Fy", "Mz"))]
    body = [[str(r["wheel"]), f"{r['kappa']:.2f}", f"{r['alpha_deg']:.1f}", f"{r['Fz']:.0f}",
             *(f"{r[f'{m}_{c}']:.{1 if c == 'Mz' else 0}f}" for m in MODELS for c in ("Fx", "Fy", "Mz"))]
            for r in rows]
    return (f"node slip sweep (fused = {fusion_method}; alpha in deg, forces N, moments N m)\n"
            + table(header, body, markdown=False))
