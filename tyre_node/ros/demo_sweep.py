"""The node part of `tyre demo`: start the node in the background, drive a scripted slip sweep on
every wheel over real DDS, print the three forces per wheel, stop the node cleanly."""
from __future__ import annotations

import math
import os
import signal
from pathlib import Path
from typing import Callable, Sequence

from tyre_node.contract import MODELS, WHEELS

WHEEL_LOADS = {"fl": 4200.0, "fr": 4200.0, "rl": 3600.0, "rr": 3600.0}  # N, a front-heavy car
SLIP_RATIOS = (-0.3, -0.1, -0.03, 0.0, 0.03, 0.1, 0.3)
SLIP_ANGLES_DEG = (-8.0, -3.0, -1.0, 1.0, 3.0, 8.0)


def sweep_points() -> list[dict[str, float]]:
    """Pure longitudinal slip, then pure side slip (steady: each state stands on its own)."""
    points = [{"slip_ratio": k, "slip_angle": 0.0} for k in SLIP_RATIOS]
    points += [{"slip_ratio": 0.0, "slip_angle": math.radians(a)} for a in SLIP_ANGLES_DEG]
    return points


def run_sweep_demo(wheels: Sequence[str] = WHEELS, namespace: str = "/demo",
                   fusion_method: str = "linear", tir_file: str | Path | None = None,
                   timeout_s: float = 30.0,
                   echo: Callable[[str], None] | None = print) -> list[dict[str, float | str]]:
    """Run the sweep and return one row per (wheel, point): inputs and Fx, Fy, Mz of pacejka,
    brush and fused. Raises RuntimeError if the node does not answer or does not stop cleanly."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback
    from tyre_node.ros.harness import ForceClient, NodeProcess

    ros_args = ["-r", f"__ns:={namespace}", "-p", f"wheels:=[{', '.join(wheels)}]",
                "-p", f"fusion.method:={fusion_method}"]
    if tir_file is not None:
        tir = Path(tir_file).resolve()
        ros_args += ["-p", f"pacejka.tir_file:={tir}", "-p", f"model_dirs:={tir.parent}"]
    points = sweep_points()
    proc = NodeProcess(ros_args).start()
    client = ForceClient(wheels, namespace=namespace)
    try:
        client.wait_for_node(timeout=timeout_s, proc=proc)
        for w in wheels:
            for k, p in enumerate(points):
                state = {**p, "vertical_load": WHEEL_LOADS.get(w, 4000.0)}
                client.publish_state(w, state, stamp_ns=(k + 1) * 1_000_000_000)
        client.wait_until(lambda: all(client.count(w, m) >= len(points) for w in wheels
                                      for m in MODELS),
                          timeout_s, proc, "the sweep's outputs")
        received = client.snapshot()
    finally:
        client.close()
        code, seconds = proc.stop(signal.SIGINT, timeout=5.0)
        log = proc.log_text()
        proc.kill()
        proc.cleanup()  # the log and the harness's own (temporary) recording
    if code != 0:
        raise RuntimeError(f"the node did not stop cleanly (exit {code}):\n{log}")
    rows = _rows(wheels, points, received)
    if echo is not None:
        echo(format_table(rows, fusion_method))
        echo(f"node stopped cleanly in {seconds:.2f} s")
    return rows


def _rows(wheels, points, received) -> list[dict[str, float | str]]:
    rows = []
    for w in wheels:
        by_stamp = {m: {r.stamp_ns: r.values for r in received[(w, m)]}
                    for m in MODELS}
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
    head = (f"{'wheel':>5} {'kappa':>6} {'alpha':>6} {'Fz':>6} | "
            f"{'pacejka Fx':>10} {'Fy':>7} {'Mz':>6} | {'brush Fx':>8} {'Fy':>7} {'Mz':>6} | "
            f"{'fused Fx':>8} {'Fy':>7} {'Mz':>6}")
    lines = [f"node slip sweep (fused = {fusion_method}; alpha in deg, forces N, moments N m)",
             head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['wheel']:>5} {r['kappa']:6.2f} {r['alpha_deg']:6.1f} {r['Fz']:6.0f} | "
            f"{r['pacejka_Fx']:10.0f} {r['pacejka_Fy']:7.0f} {r['pacejka_Mz']:6.1f} | "
            f"{r['brush_Fx']:8.0f} {r['brush_Fy']:7.0f} {r['brush_Mz']:6.1f} | "
            f"{r['fused_Fx']:8.0f} {r['fused_Fy']:7.0f} {r['fused_Mz']:6.1f}")
    return "\n".join(lines)
