"""Magic Formula speed: MF 6.1 combined-slip batch throughput and single-point latency, for all
outputs and for the wheel's subset (``outputs=WHEEL_OUTPUTS``), against floors of the same run:

- batch: one ``np.sin`` pass over the same 1e5-element array (goal: MF within 30x of it);
- point: a python function call doing 20 float multiply-adds (a feel for this interpreter's speed).
- replay: `physics.wheel.replay` (MF + relaxation + brush over one wheel's series), as it is and
  with its MF asked for WHEEL_OUTPUTS only (what it gets from the one-line change in wheel.py).
- engines (issue 17): the point with WHEEL_OUTPUTS and `wheel.step` by numba (kernel.py, what the
  node uses) against the plain path (the same equation functions run by CPython on python floats);
  the AST-rewriting kernel these replaced was measured in one run with both (README figures);
- start-up: importing the MF module (numba included) and the first call, cold (empty numba cache:
  compiling) and cached, each in a fresh interpreter.
Times are CPU time of this process (``time.process_time``: one core, robust to other load on the
machine), medians over repeats; the start-up figures are wall time of fresh interpreters. Run:
``python -m bench mf`` (or ``make bench``).
"""
from __future__ import annotations

import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tyre_node.physics.mf import OUTPUT_COLUMNS, WHEEL_OUTPUTS, MagicFormula, result_type, solver
from tyre_node.physics.tir import read_tir

TYRE = Path(__file__).resolve().parents[1] / "config" / "tyres" / "MagicFormula61_Paramerters.tir"
N_BATCH = 100_000
N_REPLAY = 200_000
REPEATS = 9
REPO = Path(__file__).resolve().parents[1]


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


_KEEP = tuple(len(OUTPUT_COLUMNS) if c == "limited" else OUTPUT_COLUMNS.index(c)
              for c in ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "Kxk", "Kya", "2a", "mux", "muy", "sigmax", "sigmay",
                        "limited"))
_WheelResult = result_type(WHEEL_OUTPUTS)


class _PlainMF(MagicFormula):
    """evaluate_point by CPython running `solver.solve` on python floats (no compilation)."""

    def evaluate_point(self, Fz, kappa, alpha, gamma=0.0, phit=0.0, Vx=None, P=None, omega=None,
                       road_friction=1.0, outputs=None):  # type: ignore[override]
        with np.errstate(all="ignore"):
            r = solver.solve(self._p, self.modes, Fz, kappa, alpha, gamma, phit, Vx, P, omega, road_friction,
                             False)
        return tuple.__new__(_WheelResult, [r[i] for i in _KEEP])


_START = ("import time; t0 = time.perf_counter(); from tyre_node.physics.mf import MagicFormula; "
          "t1 = time.perf_counter(); from tyre_node.physics.tir import read_tir; "
          f"mf = MagicFormula(read_tir({str(TYRE)!r}), 111); t2 = time.perf_counter(); "
          "mf.evaluate_point(4000.0, 0.05, 0.02); t3 = time.perf_counter(); print(t1 - t0, t3 - t2)")


def start_up() -> dict[str, float]:
    """Import time and first-call time in fresh interpreters: cold (empty numba cache) and cached."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        runs = []
        for _ in range(2):
            out = subprocess.run([sys.executable, "-c", _START], env=env, cwd=REPO, check=True,
                                 capture_output=True, text=True).stdout.split()
            runs.append((float(out[0]), float(out[1])))
    return {"import": min(runs[0][0], runs[1][0]), "first call, cold": runs[0][1], "first call, cached": runs[1][1]}


def engine_comparison(tp) -> None:
    """numba against the plain path on the same points: point (WHEEL_OUTPUTS) and wheel.step."""
    from tyre_node.physics.wheel import WheelInput, WheelModel, WheelState, step
    numba_mf, plain_mf = MagicFormula(tp, 111), _PlainMF(tp, 111)
    numba_mf.warm_up(WHEEL_OUTPUTS)
    rng = np.random.default_rng(2)
    points = [(float(rng.uniform(0.3, 1.6) * tp["FNOMIN"]), float(rng.uniform(-0.3, 0.3)),
               float(rng.uniform(-0.25, 0.25)), float(rng.uniform(-0.05, 0.05)), 0.0, float(rng.uniform(5.0, 40.0)),
               tp["INFLPRES"]) for _ in range(2000)]
    samples = [WheelInput(Fz=a[0], kappa=a[1], alpha=a[2], gamma=a[3], Vx=a[5]) for a in points]
    engines = {"numba": numba_mf.point_kernel(WHEEL_OUTPUTS), "plain python": plain_mf.evaluate_point}
    for name, fn in engines.items():  # the same numbers from both
        assert np.allclose(fn(*points[1])[:-1], engines["numba"](*points[1])[:-1], rtol=1e-12, atol=1e-9), name
    floor = _median_time(lambda: [_python_floor(0.3) for _ in range(2000)]) / 2000
    print(f"  engines (CPU time, load average {os.getloadavg()[0]:.1f}; floor {floor * 1e6:.2f} us):")
    for name, fn in engines.items():
        count = 100 if name == "plain python" else 2000
        model = WheelModel(numba_mf if name == "numba" else plain_mf)

        def run_points(fn=fn, count=count) -> None:
            for a in points[:count]:
                fn(*a)

        def run_steps(model=model, count=count) -> None:
            state = WheelState()
            for j, sample in enumerate(samples[:count]):
                step(model, state, sample, 1_000_000 * j)

        point = _median_time(run_points) / count
        wheel = _median_time(run_steps) / count
        print(f"    {name:13s}: point(WHEEL) {point * 1e6:8.2f} us, wheel.step {wheel * 1e6:8.2f} us "
              f"(budget <= 20 us)")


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


AST_KERNEL_REVISION = "5a9fcdc"  # the last main commit with the AST-rewriting kernel (issue 17)


def _with_the_ast_kernel() -> None:
    """The three engines side by side (bench/compare_engines.py), where git still has that commit."""
    from bench import compare_engines
    found = subprocess.run(["git", "-C", str(REPO), "cat-file", "-e", f"{AST_KERNEL_REVISION}^{{commit}}"],
                           capture_output=True).returncode == 0
    if not found:
        print(f"  (no git commit {AST_KERNEL_REVISION} here: the AST-kernel comparison is skipped)")
        return
    compare_engines.main(AST_KERNEL_REVISION)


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
    mf.evaluate(Fz[:10], kappa[:10], alpha[:10], gamma[:10], 0.0, Vx[:10], outputs=WHEEL_OUTPUTS)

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

    engine_comparison(tp)
    _with_the_ast_kernel()
    costs = start_up()
    print(f"  start-up, fresh interpreter: import tyre_node.physics.mf {costs['import']:.2f} s (numba included); "
          f"first call {costs['first call, cold']:.1f} s with an empty numba cache (compiling), "
          f"{costs['first call, cached']:.2f} s from the cache")

    now, after = _replay_rates(tp)
    print(f"  wheel.replay, {N_REPLAY:.0e} states: {now:11,.0f} states/s as is; {after:11,.0f} states/s with "
          "its MF on WHEEL_OUTPUTS (goal >= 500,000)")


if __name__ == "__main__":
    main()
