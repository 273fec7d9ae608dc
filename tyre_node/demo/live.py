"""The demo's live view: a small rclpy monitor node in the demo process, and the one-line summary.

`DemoMonitor` (own rclpy context, own executor thread) subscribes to `/diagnostics` (the tyre
node's per-wheel live RMSE of each model against the reference, its active models and recorder),
to every wheel's `force/fused_std` (the learned fusion's standard deviation, shown live next to the
RMSE) and to the demo driver's `sim/vehicle` record (speed, lateral acceleration); it is also the
parameter client that switches the node at run time (SetParameters / GetParameters services).

Every /diagnostics message is kept as a `DiagSample` for the report's error-over-time plot. The
4-wheel RMSE of a model is sqrt(sum_w n_w RMSE_w^2 / sum_w n_w), n_w the wheel's window count,
i.e. the RMSE over all pairs in the windows.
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
class WheelDiag:
    rmse: dict[str, dict[str, float]]   # model -> channel -> RMSE (NaN without pairs)
    window: int
    pairs: int
    references: int
    inputs: int
    dropped: int
    input_rate_hz: float
    fusion_method: str


@dataclass
class DiagSample:
    """One /diagnostics message of the tyre node, parsed."""
    wall_s: float                       # time.monotonic() when received
    stamp_s: float                      # header stamp (sim time with use_sim_time)
    wheels: dict[str, WheelDiag]
    node: dict[str, str] = field(default_factory=dict)

    def combined_rmse(self, model: str, channel: str) -> float:
        """RMSE over all wheels' windows (NaN when no wheel has pairs)."""
        num = den = 0
        for w in self.wheels.values():
            value = w.rmse.get(model, {}).get(channel, math.nan)
            if w.window > 0 and math.isfinite(value):
                num += w.window * value * value
                den += w.window
        return math.sqrt(num / den) if den else math.nan

    @property
    def fusion_method(self) -> str:
        return self.node.get("fusion_method", "")


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _int(text: str) -> int:
    try:
        return int(text)
    except (TypeError, ValueError):
        return 0


def parse_diagnostics(msg: Any, node_fqn: str, wall_s: float) -> DiagSample | None:
    """The tyre node's statuses (named '<fqn>: wheel <w>' and '<fqn>: node') of one message."""
    from tyre_node.ros.diagnostics import node_statuses

    node_values, wheel_values = node_statuses(msg, node_fqn)
    node = node_values or {}
    wheels: dict[str, WheelDiag] = {}
    for wheel, values in wheel_values.items():
        wheels[wheel] = WheelDiag(
            rmse={m: {c: _float(values.get(contract.rmse_key(m, c), "")) for c in CHANNELS} for m in MODELS},
            window=_int(values.get("rmse_window", "0")), pairs=_int(values.get("reference_pairs", "0")),
            references=_int(values.get("references", "0")),
            inputs=_int(values.get("inputs", "0")), dropped=_int(values.get("dropped", "0")),
            input_rate_hz=_float(values.get("input_rate_hz", "")),
            fusion_method=values.get("fusion_method", ""))
    if not wheels and not node:
        return None
    stamp = msg.header.stamp
    return DiagSample(wall_s, stamp.sec + 1e-9 * stamp.nanosec, wheels, node)


class DemoMonitor:
    """Subscriber to /diagnostics and sim/vehicle, and parameter client of the tyre node."""

    def __init__(self, namespace: str = "/vehicle", node_name: str = contract.NODE_NAME) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from tyre_node.demo.drive import VEHICLE_TOPIC
        from tyre_node.ros.remote import ClientNode, RemoteParameters

        self.ns = namespace.rstrip("/")
        self.target = f"{self.ns}/{node_name}"
        self._client = ClientNode(f"tyre_demo_monitor_{os.getpid()}", namespace=self.ns)
        self.node = self._client.node
        self._lock = threading.Lock()
        self.diagnostics: list[DiagSample] = []
        self.vehicle: dict[str, float] = {}
        self.vehicle_wall_s = 0.0
        self.fused_std: dict[str, tuple[float, float, float]] = {}   # wheel -> latest sigma (Fx, Fy, Mz)
        self.fused_std_wall_s = 0.0
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self._subs = [
            self.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._on_diagnostics,
                                          reliable),
            self.node.create_subscription(JointState, f"{self.ns}/{VEHICLE_TOPIC}", self._on_vehicle, 10)]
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
            self.fused_std[wheel] = (w.force.x, w.force.y, w.torque.z)
            self.fused_std_wall_s = time.monotonic()

    def _on_vehicle(self, msg: Any) -> None:
        with self._lock:
            # a short message gives fewer channels, not a crash of the monitor
            self.vehicle = dict(zip(msg.name, msg.position, strict=False))
            self.vehicle_wall_s = time.monotonic()

    # ------------------------------------------------------------------ queries
    def latest(self, since_wall_s: float = 0.0) -> DiagSample | None:
        """The newest /diagnostics of the tyre node received after `since_wall_s`."""
        with self._lock:
            last = self.diagnostics[-1] if self.diagnostics else None
        return last if last is not None and last.wall_s >= since_wall_s else None

    def history(self, since_wall_s: float = 0.0) -> list[DiagSample]:
        with self._lock:
            return [d for d in self.diagnostics if d.wall_s >= since_wall_s]

    def vehicle_state(self, since_wall_s: float = 0.0) -> dict[str, float]:
        """The latest sim/vehicle record, if received after `since_wall_s` (else empty)."""
        with self._lock:
            return dict(self.vehicle) if self.vehicle_wall_s >= since_wall_s else {}

    def latest_fused_std(self, since_wall_s: float = 0.0) -> tuple[float, float, float] | None:
        """The mean over the wheels of the latest force/fused_std (sigma Fx, Fy, Mz), if one arrived
        after `since_wall_s` (None: the node serves no learned fusion, or not yet)."""
        with self._lock:
            if self.fused_std_wall_s < since_wall_s or not self.fused_std:
                return None
            rows = list(self.fused_std.values())
        return tuple(sum(r[i] for r in rows) / len(rows) for i in range(3))  # type: ignore[return-value]

    def node_ready(self) -> bool:
        """The node's parameter services are up (it has finished building its models)."""
        return self.parameters.ready()

    # ------------------------------------------------------------------ parameters
    def set_parameters(self, values: Sequence[tuple[str, Any]], timeout: float = 20.0) -> list[Any]:
        """SetParameters in the given order (one validation each); the list of results."""
        return self.parameters.set(values, timeout=timeout)

    def get_parameters(self, names: Sequence[str], timeout: float = 10.0) -> dict[str, Any]:
        return self.parameters.get(names, timeout)

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> "DemoMonitor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _fmt(value: float, width: int = 5) -> str:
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
        errors = " ".join(f"{m} {_fmt(diag.combined_rmse(m, 'Fx'), 4)}/{_fmt(diag.combined_rmse(m, 'Fy'), 4)}"
                          for m in MODELS)
        rate = sum(w.input_rate_hz for w in diag.wheels.values() if math.isfinite(w.input_rate_hz))
        drops = sum(w.dropped for w in diag.wheels.values())
        parts.append(f"| live RMSE Fx/Fy [N]: {errors} (fused={diag.fusion_method}) "
                     f"| {rate:4.0f} states/s, {drops} dropped")
    if fused_std is not None:
        parts.append(f"| fused sigma Fx/Fy [N]: {_fmt(fused_std[0], 4)}/{_fmt(fused_std[1], 4)}")
    return " ".join(parts)
