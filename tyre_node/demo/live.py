"""The demo's live view: a small rclpy monitor node in the demo process, and the one-line summary.

`DemoMonitor` (a `ros.remote.ClientNode`) keeps every `/diagnostics` of the tyre node (read by
`ros.diagnostics.node_statuses`) as a `DiagSample` and the latest `force/fused_std` of every wheel,
and is the parameter client that switches the node at run time (`parameters`, a
`ros.remote.RemoteParameters`). The 4-wheel RMSE of a model is
sqrt(sum_w n_w RMSE_w^2 / sum_w n_w), n_w the wheel's window count: the RMSE over all pairs in the windows.
"""
from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from tyre_node import contract
from tyre_node.contract import FORCE_CHANNELS, MODELS

CHANNELS: tuple[str, ...] = FORCE_CHANNELS


@dataclass
class DiagSample:
    """One /diagnostics message of the tyre node: its wheel and node statuses' values."""
    wall_s: float                       # time.monotonic() when received
    stamp_s: float                      # header stamp (sim time with use_sim_time)
    wheels: dict[str, dict[str, str]]   # wheel -> its status's values
    node: dict[str, str] = field(default_factory=dict)

    def value(self, wheel: str, key: str) -> float:
        """A wheel's value as a number (NaN when missing or not a number)."""
        try:
            return float(self.wheels[wheel][key])
        except (KeyError, ValueError):
            return math.nan

    def window(self, wheel: str) -> int:
        n = self.value(wheel, "rmse_window")
        return int(n) if math.isfinite(n) else 0

    def rmse(self, wheel: str, model: str, channel: str) -> float:
        return self.value(wheel, contract.rmse_key(model, channel))

    def total(self, key: str) -> float:
        """A value summed over the wheels (those that report it)."""
        return sum(v for v in (self.value(w, key) for w in self.wheels) if math.isfinite(v))

    def combined_rmse(self, model: str, channel: str) -> float:
        """RMSE over all wheels' windows (NaN when no wheel has pairs)."""
        num = den = 0
        for w in self.wheels:
            value, n = self.rmse(w, model, channel), self.window(w)
            if n > 0 and math.isfinite(value):
                num += n * value * value
                den += n
        return math.sqrt(num / den) if den else math.nan

    @property
    def fusion_method(self) -> str:
        return self.node.get("fusion_method", "")


def parse_diagnostics(msg: Any, node_fqn: str, wall_s: float) -> DiagSample | None:
    """The tyre node's statuses of one message (None when it has none)."""
    from tyre_node.ros.diagnostics import node_statuses

    node, wheels = node_statuses(msg, node_fqn)
    if not wheels and not node:
        return None
    return DiagSample(wall_s, msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, wheels, node or {})


class DemoMonitor:
    """Subscriber to /diagnostics and force/fused_std, and parameter client of the tyre node."""

    def __init__(self, namespace: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from tyre_node.ros.remote import ClientNode, RemoteParameters

        self.ns = namespace.rstrip("/")
        self.target = f"{self.ns}/{contract.NODE_NAME}"
        self._client = ClientNode(f"tyre_demo_monitor_{os.getpid()}", namespace=self.ns)
        self.node = self._client.node
        self._lock = threading.Lock()
        self.diagnostics: list[DiagSample] = []
        self.fused_std: dict[str, tuple[float, tuple[float, float, float]]] = {}  # wheel -> (wall s, sigma)
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self._subs = [self.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                                    self._on_diagnostics, reliable)]
        self._subs += [self.node.create_subscription(
            WrenchStamped, contract.force_topic(w, contract.FUSED_STD, self.ns),
            lambda msg, w=w: self._on_fused_std(w, msg), 10) for w in contract.WHEELS]
        self.parameters = RemoteParameters(self.node, self.target)
        self._client.spin("demo-monitor")

    def _on_diagnostics(self, msg: Any) -> None:
        sample = parse_diagnostics(msg, self.target, time.monotonic())
        if sample is not None:
            with self._lock:
                self.diagnostics.append(sample)

    def _on_fused_std(self, wheel: str, msg: Any) -> None:
        w = msg.wrench
        with self._lock:
            self.fused_std[wheel] = (time.monotonic(), (w.force.x, w.force.y, w.torque.z))

    def latest(self, since_wall_s: float = 0.0) -> DiagSample | None:
        """The newest /diagnostics of the tyre node received after `since_wall_s`."""
        with self._lock:
            last = self.diagnostics[-1] if self.diagnostics else None
        return last if last is not None and last.wall_s >= since_wall_s else None

    def history(self, since_wall_s: float = 0.0) -> list[DiagSample]:
        with self._lock:
            return [d for d in self.diagnostics if d.wall_s >= since_wall_s]

    def latest_fused_std(self, since_wall_s: float = 0.0) -> tuple[float, float, float] | None:
        """The mean over the wheels of the latest force/fused_std (sigma Fx, Fy, Mz), if one arrived
        after `since_wall_s` (None: the node serves no learned fusion, or not yet)."""
        with self._lock:
            rows = [sigma for _, sigma in self.fused_std.values()]
            newest = max((t for t, _ in self.fused_std.values()), default=-math.inf)
        if newest < since_wall_s:
            return None
        return tuple(sum(r[i] for r in rows) / len(rows) for i in range(3))  # type: ignore[return-value]

    def __enter__(self) -> "DemoMonitor":
        return self

    def __exit__(self, *exc: object) -> None:
        self._client.close()


def _fmt(value: float, width: int = 4) -> str:
    return f"{value:{width}.0f}" if math.isfinite(value) else " " * (width - 1) + "-"


def summary_line(elapsed_s: float, phase: str, vehicle: Mapping[str, float], diag: DiagSample | None,
                 legs: Sequence[str] = (), fused_std: tuple[float, float, float] | None = None) -> str:
    """`[  12 s] train random/dry t=10.0 s v=23.4 m/s ay=+3.2 | Fx/Fy RMSE N: pacejka 120/340 ...
    | fused sigma Fx/Fy [N]: 41/ 38` (the last part with the learned fusion's std only)."""
    parts = [f"[{elapsed_s:5.0f} s] {phase:<8}"]
    if vehicle:
        leg = int(vehicle.get("leg", -1))
        name = legs[leg] if 0 <= leg < len(legs) else ""
        parts.append(f"{name:<20} t={vehicle.get('t', math.nan):6.1f} s v={vehicle.get('speed', math.nan):5.1f} m/s "
                     f"ay={vehicle.get('ay', math.nan):+5.1f} m/s2")
    else:
        parts.append("waiting for the simulator".ljust(60))
    if diag is None:
        parts.append("| no diagnostics yet")
    else:
        errors = " ".join(f"{m} {_fmt(diag.combined_rmse(m, 'Fx'))}/{_fmt(diag.combined_rmse(m, 'Fy'))}"
                          for m in MODELS)
        parts.append(f"| live RMSE Fx/Fy [N]: {errors} (fused={diag.fusion_method}) "
                     f"| {diag.total('input_rate_hz'):4.0f} states/s, {diag.total('dropped'):.0f} dropped")
    if fused_std is not None:
        parts.append(f"| fused sigma Fx/Fy [N]: {_fmt(fused_std[0])}/{_fmt(fused_std[1])}")
    return " ".join(parts)
