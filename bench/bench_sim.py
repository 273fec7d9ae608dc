"""Simulator speed: sim seconds per wall second, per-step cost, and the MF floor it stands on.

The floor is the plant's own work per internal step, four scalar Magic Formula evaluations
(`MagicFormula.evaluate_point`), timed in the same run on the same operating points; the
vehicle model, driver and relaxation are the rest. Medians of repeated runs.
"""
from __future__ import annotations

import os
import statistics
import time

import numpy as np

from tyre_node.sim import simulate
from tyre_node.sim.integrator import Simulator
from tyre_node.sim.plant import PlantConfig, TyrePlant

REPEATS = 5


def _median_time(fn, repeats: int = REPEATS) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _mf_floor(points: np.ndarray, plant: TyrePlant) -> float:
    """Median seconds for 4 evaluate_point calls (one internal step's tyre work)."""
    mf, p = plant.mf, plant.pressure
    rows = points.tolist()

    def run() -> None:
        for fz, k, a, g, vx, om, mu in rows:
            mf.evaluate_point(fz, k, a, g, 0.0, vx, p, om, mu)
    return _median_time(run) / (len(rows) / 4)


def _publish_cost(n: int = 2000) -> float | None:
    """Median seconds to publish one sample (4 states + 4 references + /clock) on real DDS."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        import rclpy

        from tyre_node.sim.publisher import SimPublisher
    except ImportError:
        return None
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_tyre_sim", context=ctx)
    try:
        sim = Simulator("slalom", rate=100.0)
        samples = [sim.next_sample() for _ in range(100)]
        pub = SimPublisher(node, sim.channels)

        def run() -> None:
            for k in range(n):
                pub.publish(samples[k % len(samples)])
        return _median_time(run, 3) / n
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def main() -> None:
    duration, rate = 4.0, 100.0
    for name in ("slalom", "random"):
        wall = _median_time(lambda name=name: simulate(name, duration=duration, rate=rate, seed=1), 3)
        steps = duration * 1000
        run = simulate(name, duration=duration, rate=rate, seed=1)
        st = {c: run.channel(c).ravel() for c in run.channels}
        points = np.column_stack([st["vertical_load"], st["slip_ratio"], st["slip_angle"], st["inclination_angle"],
                                  st["longitudinal_speed"], st["angular_speed"], st["road_friction"]])
        floor = _mf_floor(points, TyrePlant(PlantConfig(), 1))
        per_step = wall / steps
        print(f"{name:8s} 1 kHz internal: {duration / wall:6.2f} sim s per wall s, {per_step * 1e6:7.1f} us/step; "
              f"MF floor (4 x evaluate_point) {floor * 1e6:7.1f} us/step = {floor / per_step:5.1%} of the step")
    cost = _publish_cost()
    if cost is not None:
        print(f"publish one sample (9 messages, no subscriber): {cost * 1e6:7.1f} us "
              f"-> at most {1 / cost:,.0f} samples/s")


if __name__ == "__main__":
    main()
