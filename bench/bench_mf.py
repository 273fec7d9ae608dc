"""Magic Formula speed: MF 6.1 combined-slip batch throughput and single-point latency, for all
outputs and for the wheel's subset (``outputs=WHEEL_OUTPUTS``), against floors of the same run:

- batch: one ``np.sin`` pass over the same 1e5-element array (goal: MF within 30x of it);
- point: a python function call doing 20 float multiply-adds (a feel for this interpreter's speed).
- replay: `physics.wheel.replay` (MF + relaxation + brush over one wheel's series), as it is and
  with its MF asked for WHEEL_OUTPUTS only (what it gets from the one-line change in wheel.py).
Times are CPU time of this process (``time.process_time``: one core, robust to other load on the
machine), medians over repeats. Run: ``python -m bench mf`` (or ``make bench``).
"""
from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

import numpy as np

from tyre_node.physics.mf import WHEEL_OUTPUTS, MagicFormula
from tyre_node.physics.tir import read_tir

TYRE = Path(__file__).resolve().parents[1] / "config" / "tyres" / "MagicFormula61_Paramerters.tir"
N_BATCH = 100_000
N_REPLAY = 200_000
REPEATS = 9


def _median_time(fn, repeats: int = REPEATS, number: int = 1) -> float:
    times = []
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(number):
            fn()
        times.append((time.process_time() - start) / number)
    return statistics.median(times)


def _python_floor(x: float) -> float:
    y = x
    for c in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0):
        y = y * c + x
    return y


def _per_point(fn, points) -> float:
    per_point = []
    for _ in range(REPEATS):
        start = time.process_time()
        for args in points:
            fn(*args)
        per_point.append((time.process_time() - start) / len(points))
    return statistics.median(per_point)


class _WheelSubsetMF(MagicFormula):
    """A MagicFormula whose batch path is asked for WHEEL_OUTPUTS only (what replay reads)."""

    def evaluate(self, *args, **kwargs):  # type: ignore[override]
        kwargs.setdefault("outputs", WHEEL_OUTPUTS)
        return super().evaluate(*args, **kwargs)


def _replay_rates(tp) -> tuple[float, float]:
    from tyre_node.physics.wheel import WheelModel, replay
    rng = np.random.default_rng(1)
    inputs = {"Fz": rng.uniform(0.3, 1.6, N_REPLAY) * tp["FNOMIN"], "kappa": rng.uniform(-0.2, 0.2, N_REPLAY),
              "alpha": rng.uniform(-0.2, 0.2, N_REPLAY), "gamma": rng.uniform(-0.05, 0.05, N_REPLAY),
              "Vx": rng.uniform(5.0, 40.0, N_REPLAY)}
    stamps = np.arange(N_REPLAY, dtype=np.int64) * 10_000_000
    rates = []
    for mf in (MagicFormula(tp, 111), _WheelSubsetMF(tp, 111)):
        model = WheelModel(mf)
        replay(model, {k: v[:100] for k, v in inputs.items()}, stamps[:100])
        rates.append(N_REPLAY / _median_time(lambda model=model: replay(model, inputs, stamps), repeats=3))
    return rates[0], rates[1]


def main() -> None:
    tp = read_tir(TYRE)
    mf = MagicFormula(tp, 111)
    rng = np.random.default_rng(0)
    Fz = rng.uniform(0.3, 1.6, N_BATCH) * tp["FNOMIN"]
    kappa = rng.uniform(-0.3, 0.3, N_BATCH)
    alpha = rng.uniform(-0.25, 0.25, N_BATCH)
    gamma = rng.uniform(-0.05, 0.05, N_BATCH)
    Vx = rng.uniform(5.0, 40.0, N_BATCH)
    mf.evaluate(Fz[:10], kappa[:10], alpha[:10], gamma[:10], 0.0, Vx[:10])
    mf.evaluate(Fz[:10], kappa[:10], alpha[:10], gamma[:10], 0.0, Vx[:10], outputs=WHEEL_OUTPUTS)  # compiles

    floor = _median_time(lambda: np.sin(kappa), repeats=25, number=10)
    batch = _median_time(lambda: mf.evaluate(Fz, kappa, alpha, gamma, 0.0, Vx), repeats=5)
    subset = _median_time(lambda: mf.evaluate(Fz, kappa, alpha, gamma, 0.0, Vx, outputs=WHEEL_OUTPUTS), repeats=5)
    floor_after = _median_time(lambda: np.sin(kappa), repeats=25, number=10)
    floor = min(floor, floor_after)
    print(f"MF 6.1 combined slip, {N_BATCH:.0e} points, use_mode 111 ({TYRE.name})")
    print(f"  np.sin floor          : {floor * 1e3:8.3f} ms")
    print(f"  batch, all outputs    : {batch * 1e3:8.2f} ms = {N_BATCH / batch:11,.0f} /s -> "
          f"{batch / floor:5.1f}x floor")
    print(f"  batch, WHEEL_OUTPUTS  : {subset * 1e3:8.2f} ms = {N_BATCH / subset:11,.0f} /s -> "
          f"{subset / floor:5.1f}x floor (goal <= 30x)")

    points = [(float(Fz[i]), float(kappa[i]), float(alpha[i]), float(gamma[i]), 0.0, float(Vx[i]), tp["INFLPRES"])
              for i in range(200)]
    mf.warm_up()
    point_fn = mf.point_kernel(WHEEL_OUTPUTS)
    py_floor = _median_time(lambda: _python_floor(0.3), number=2000)
    full = _per_point(mf.evaluate_point, points)
    wheel = _per_point(lambda *a: mf.evaluate_point(*a, outputs=WHEEL_OUTPUTS), points)
    kernel = _per_point(point_fn, points)
    zero_camber = _median_time(lambda: point_fn(5000.0, 0.05, 0.05, 0.0, 0.0, 20.0, tp["INFLPRES"]), number=200)
    with_omega = _median_time(lambda: point_fn(5000.0, 0.05, 0.05, 0.02, 0.0, 20.0, tp["INFLPRES"], 60.0),
                              number=200)
    print(f"  python floor          : {py_floor * 1e6:8.3f} us (call + 20 float ops)")
    print(f"  evaluate_point, all   : {full * 1e6:8.2f} us/call = {full / py_floor:4.0f} floors "
          "(random points, camber != 0)")
    print(f"  evaluate_point, WHEEL : {wheel * 1e6:8.2f} us/call = {wheel / py_floor:4.0f} floors "
          "(outputs=WHEEL_OUTPUTS)")
    print(f"  point_kernel(WHEEL)   : {kernel * 1e6:8.2f} us/call = {kernel / py_floor:4.0f} floors (goal <= 14 us)")
    print(f"    gamma = 0           : {zero_camber * 1e6:8.2f} us/call")
    print(f"    omega given         : {with_omega * 1e6:8.2f} us/call")
    print(f"  (machine check: math.sin call {_median_time(lambda: math.sin(0.3), number=5000) * 1e9:.0f} ns)")

    now, after = _replay_rates(tp)
    print(f"  wheel.replay, {N_REPLAY:.0e} states: {now:11,.0f} states/s as is; {after:11,.0f} states/s with "
          "its MF on WHEEL_OUTPUTS (goal >= 500,000)")


if __name__ == "__main__":
    main()
