"""Wheel evaluator figures: one-wheel MF + brush latency per call (the node's hot path) and
sequence replay throughput (the trainer's path), each against a floor measured in the same run.

Floors: for the scalar path, a python call of a 9-float-argument function doing ~30 float ops
(what any pure-python per-sample step costs at the least); for the sequence path, one np.sin
pass over an array of the same length. Medians of repeated runs; one core. Times are CPU time of
this process (``time.process_time``, as bench_mf): on this shared machine wall time mostly measures
the other users (at a load average of 11, a 2 us call read 70 us of wall time).
"""
from __future__ import annotations

import math
import os
import statistics
import time
from dataclasses import replace
from typing import Callable

import numpy as np

from tyre_node.physics.brush import brush_point, twin_point
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.physics.transient import relax_sequence
from tyre_node.physics.wheel import WheelInput, WheelModel, WheelState, replay, step
from tyre_node.resources import default_tir_path


def _per_call_us(fn: Callable[[int], None], calls: int, repeats: int = 7) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn(calls)
        times.append((time.process_time() - t0) / calls)
    return 1e6 * statistics.median(times)


def _median_s(fn: Callable[[], object], repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def _floor_function(a: float, b: float, c: float, d: float, e: float, f: float, g: float, h: float,
                    i: float) -> tuple[float, float, float]:
    x = a * b + c * d - e * f + g * h * i
    y = math.sin(x) + a * c - b * d + e * g - f * h
    z = x * y + math.sqrt(abs(x)) - y * i + a - b + c - d
    return x, y, z


def scalar_latency(model: WheelModel, calls: int = 20_000) -> dict[str, float]:
    rng = np.random.default_rng(0)
    fz = (4000 + 1500 * rng.standard_normal(calls)).clip(500, 8000).tolist()
    kappa = (0.05 * rng.standard_normal(calls)).tolist()
    alpha = (0.05 * rng.standard_normal(calls)).tolist()
    samples = [WheelInput(Fz=f, kappa=k, alpha=a, Vx=16.7) for f, k, a in zip(fz, kappa, alpha, strict=True)]
    mf = model.mf

    def run_step(n: int, wheel: WheelModel = model, fusion: WheelModel | None = None) -> None:
        state = WheelState()
        for j in range(n):
            step(wheel, state, samples[j], 1_000_000 * j, fusion)

    nonlinear = replace(model, relaxation="nonlinear")
    # a learned checkpoint with a relaxation scale: the node carries a second slip state for the fused path
    nonlinear_scaled = replace(nonlinear, relaxation_scale=(2.5, 0.9))

    def run_step_nonlinear(n: int) -> None:
        run_step(n, nonlinear)

    def run_step_nonlinear_scaled(n: int) -> None:
        run_step(n, nonlinear, nonlinear_scaled)

    def run_mf(n: int) -> None:
        for j in range(n):
            mf.evaluate_point(fz[j], kappa[j], alpha[j], 0.0, 0.0, 16.7, 220000.0)

    r = mf.evaluate_point(4000.0, 0.02, 0.02, 0.0, 0.0, 16.7, 220000.0)
    twin = twin_point(r.Kxk, r.Kya, r.a2, r.mux, r.muy)

    def run_brush(n: int) -> None:
        for j in range(n):
            brush_point(*twin, 1.0, fz[j], kappa[j], alpha[j])

    def run_floor(n: int) -> None:
        for j in range(n):
            _floor_function(fz[j], kappa[j], alpha[j], 0.0, 0.0, 16.7, 220000.0, 1.0, 2.0)

    run_step(2000)  # warm-up
    run_step_nonlinear(2000)
    return {"step, relaxation linear": _per_call_us(run_step, calls),
            "step, relaxation nonlinear": _per_call_us(run_step_nonlinear, calls),
            "step, nonlinear + fused path's scaled state": _per_call_us(run_step_nonlinear_scaled, calls),
            "MF evaluate_point alone": _per_call_us(run_mf, calls),
            "brush_point alone": _per_call_us(run_brush, calls),
            "floor (python 9-arg call)": _per_call_us(run_floor, calls)}


def sequence_throughput(model: WheelModel, n: int) -> dict[str, float]:
    rng = np.random.default_rng(1)
    inputs = {"Fz": (4000 + 1500 * rng.standard_normal(n)).clip(500, 8000),
              "kappa": 0.05 * rng.standard_normal(n), "alpha": 0.05 * rng.standard_normal(n),
              "Vx": np.full(n, 16.7)}
    stamps = np.arange(n, dtype=np.int64) * 1_000_000
    dt = np.full(n, 1e-3)
    floor_s = _median_s(lambda: np.sin(inputs["kappa"]))
    replay_s = _median_s(lambda: replay(model, inputs, stamps), repeats=3)
    relax_s = _median_s(lambda: relax_sequence(inputs["kappa"], inputs["alpha"], 16.7, dt, 0.3, 0.4))
    return {f"replay (MF + {model.relaxation} relaxation + brush)": n / replay_s, "relax_sequence alone": n / relax_s,
            "floor (np.sin pass)": n / floor_s}


def main() -> None:
    model = WheelModel(MagicFormula(read_tir(default_tir_path()), use_mode=111))
    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, 1-min load average {load:.2f} (figures scale with it; "
          "compare the x-floor ratios)")
    print("one wheel, scalar path (median us per call):")
    lat = scalar_latency(model)
    floor = lat["floor (python 9-arg call)"]
    for name, us in lat.items():
        print(f"  {name:44s} {us:8.2f} us   ({us / floor:5.1f} x floor)")
    goal = max(lat["step, relaxation linear"], lat["step, relaxation nonlinear"])  # either transient.relaxation
    print(f"  goal MF + brush <= 20 us per call: {'met' if goal <= 20.0 else 'NOT met'} "
          f"({lat['step, relaxation linear']:.1f} us linear, {lat['step, relaxation nonlinear']:.1f} us nonlinear)")
    for n in (100_000, 1_000_000):
        print(f"sequence path, {n:,} states (states/s, median):")
        linear, nonlinear = (sequence_throughput(replace(model, relaxation=r), n) for r in ("linear", "nonlinear"))
        floor_key = "floor (np.sin pass)"
        thr = {**{k: v for k, v in linear.items() if k != floor_key}, **nonlinear, floor_key: linear[floor_key]}
        sin_floor = thr["floor (np.sin pass)"]
        for name, rate in thr.items():
            print(f"  {name:44s} {rate / 1e6:8.2f} M/s   ({sin_floor / rate:5.1f} x floor time)")
        ok = min(thr[f"replay (MF + {r} relaxation + brush)"] for r in ("linear", "nonlinear")) >= 500_000
        print(f"  goal replay >= 500 k states/s: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
