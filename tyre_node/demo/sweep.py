"""The sweep stage of `tyre demo`: a scripted slip sweep on every wheel of the running node over
real DDS, published from the demo's monitor node (in the node's namespace); the three forces per
wheel come back as a table."""
from __future__ import annotations

import math
import time
from typing import Any

from tyre_node import contract
from tyre_node.contract import MODELS, WHEELS

WHEEL_LOADS = {"fl": 4200.0, "fr": 4200.0, "rl": 3600.0, "rr": 3600.0}  # N, a front-heavy car
SLIP_RATIOS = (-0.3, -0.1, -0.03, 0.0, 0.03, 0.1, 0.3)
SLIP_ANGLES_DEG = (-8.0, -3.0, -1.0, 1.0, 3.0, 8.0)
# pure longitudinal slip, then pure side slip (steady: each state stands on its own)
POINTS = [(k, 0.0) for k in SLIP_RATIOS] + [(0.0, a) for a in SLIP_ANGLES_DEG]


def run_sweep(monitor: Any, node_process: Any, fusion_method: str, timeout_s: float = 30.0) -> str:
    """Publish the sweep on `monitor.node` to the tyre node running as `node_process`; the table of
    Fx, Fy, Mz of each model per wheel and point. ChildFailed if the node does not answer within
    `timeout_s` or exits."""
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from tyre_node.demo.procs import wait_until
    from tyre_node.demo.report import table

    node = monitor.node
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    received: dict[tuple[str, str], dict[int, tuple[float, float, float]]] = {(w, m): {} for w in WHEELS
                                                                              for m in MODELS}

    def on_output(msg: Any, key: tuple[str, str]) -> None:  # keyed by the stamp's seconds: the point + 1
        received[key][msg.header.stamp.sec] = (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.torque.z)

    pubs = {w: node.create_publisher(JointState, contract.state_topic(w), qos) for w in WHEELS}
    subs = [node.create_subscription(WrenchStamped, contract.force_topic(w, m),
                                     lambda msg, k=(w, m): on_output(msg, k), qos) for w in WHEELS for m in MODELS]
    try:
        wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                   and all(s.get_publisher_count() > 0 for s in subs), timeout_s,
                   "the tyre node's sweep topics", [node_process])
        time.sleep(0.2)  # the reverse direction (the node's writers seeing our readers) settles too
        for w in WHEELS:
            for k, (kappa, alpha_deg) in enumerate(POINTS):
                msg = JointState(name=["slip_ratio", "slip_angle", "vertical_load"],
                                 position=[kappa, math.radians(alpha_deg), WHEEL_LOADS[w]])
                msg.header.stamp.sec = k + 1
                pubs[w].publish(msg)
        wait_until(lambda: all(len(r) >= len(POINTS) for r in received.values()), timeout_s,
                   "the sweep's outputs", [node_process])
    finally:
        for pub in pubs.values():
            node.destroy_publisher(pub)
        for sub in subs:
            node.destroy_subscription(sub)
    rows = [[w, f"{kappa:.2f}", f"{alpha_deg:.1f}", f"{WHEEL_LOADS[w]:.0f}",
             *(f"{v + 0.0:.{1 if i == 2 else 0}f}" for m in MODELS  # + 0.0: no "-0" in the table
               for i, v in enumerate(received[(w, m)][k + 1]))]
            for w in WHEELS for k, (kappa, alpha_deg) in enumerate(POINTS)]
    header = ["wheel", "kappa", "alpha", "Fz", *(f"{m} {c}" for m in MODELS for c in ("Fx", "Fy", "Mz"))]
    return (f"node slip sweep (fused = {fusion_method}; alpha in deg, forces N, moments N m)\n"
            + table(header, rows, markdown=False))
