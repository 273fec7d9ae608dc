"""The MF hot path, three engines side by side in one run (issue 17): the AST-rewriting kernel
(kernel.py + optimise.py), numba on the unchanged equation functions (jit.py), and the plain path
(the equation functions run by CPython on python floats, numpy scalar maths).

Per engine: `point` with WHEEL_OUTPUTS (the node's MF call), `wheel.step` (MF + relaxation + brush,
one wheel), and the batch with WHEEL_OUTPUTS over 1e5 MF 6.1 combined-slip points. Medians of
repeats, wall time (perf_counter) on the same random points; the floor is a python call doing
20 float operations. Run: ``python -m bench mf_engines``.
"""
from __future__ import annotations

import math
import os
import statistics
import time
from pathlib import Path

import numpy as np

from tyre_node.physics.mf import OUTPUT_COLUMNS, WHEEL_OUTPUTS, MagicFormula, jit, result_type, solver
from tyre_node.physics.tir import read_tir
from tyre_node.physics.wheel import WheelInput, WheelModel, WheelState, step

TYRE = Path(__file__).resolve().parents[1] / "config" / "tyres" / "MagicFormula61_Paramerters.tir"
N_POINTS = 2000
N_BATCH = 100_000
REPEATS = 7
WheelResult = result_type(WHEEL_OUTPUTS)


def _median(fn, repeats: int = REPEATS) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


class _NumbaMF(MagicFormula):
    def evaluate_point(self, Fz, kappa, alpha, gamma=0.0, phit=0.0, Vx=None, P=None, omega=None,
                       road_friction=1.0, outputs=None):  # type: ignore[override]
        return tuple.__new__(WheelResult, jit.wheel_point(self._record, Fz, kappa, alpha, gamma, phit, Vx, P,
                                                           0.0 if omega is None else omega, road_friction))


class _PlainMF(MagicFormula):
    _keep = tuple(OUTPUT_COLUMNS.index(c) if c != "limited" else len(OUTPUT_COLUMNS)
                  for c in ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "Kxk", "Kya", "2a", "mux", "muy", "sigmax",
                            "sigmay", "limited"))

    def evaluate_point(self, Fz, kappa, alpha, gamma=0.0, phit=0.0, Vx=None, P=None, omega=None,
                       road_friction=1.0, outputs=None):  # type: ignore[override]
        r = solver.solve(self._p, self.modes, Fz, kappa, alpha, gamma, phit, Vx, P, omega, road_friction)
        return tuple.__new__(WheelResult, [r[i] for i in self._keep])


def _floor(x: float) -> float:
    y = x
    for c in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0):
        y = y * c + x
    return y


def main() -> None:
    tp = read_tir(TYRE)
    ast_mf, numba_mf, plain_mf = MagicFormula(tp, 111), _NumbaMF(tp, 111), _PlainMF(tp, 111)
    numba_mf._record = jit.params_record(numba_mf._p, numba_mf.modes)
    rng = np.random.default_rng(0)
    n = N_BATCH
    Fz, kappa = rng.uniform(0.3, 1.6, n) * tp["FNOMIN"], rng.uniform(-0.3, 0.3, n)
    alpha, gamma, Vx = rng.uniform(-0.25, 0.25, n), rng.uniform(-0.05, 0.05, n), rng.uniform(5.0, 40.0, n)
    P = tp["INFLPRES"]
    points = [(float(Fz[i]), float(kappa[i]), float(alpha[i]), float(gamma[i]), 0.0, float(Vx[i]), P)
              for i in range(N_POINTS)]
    samples = [WheelInput(Fz=a[0], kappa=a[1], alpha=a[2], gamma=a[3], Vx=a[5]) for a in points]
    ast_point = ast_mf.point_kernel(WHEEL_OUTPUTS)
    t0 = time.perf_counter()
    numba_mf.evaluate_point(*points[0])
    print(f"numba first call (JIT or cache load): {time.perf_counter() - t0:.2f} s")
    engines = {"AST kernel": (ast_point, ast_mf), "numba": (numba_mf.evaluate_point, numba_mf),
               "plain python": (plain_mf.evaluate_point, plain_mf)}
    for name, (fn, _mf) in engines.items():  # same numbers from every engine
        a, b = np.array(fn(*points[1])[:-1]), np.array(ast_point(*points[1])[:-1])
        assert np.allclose(a, b, rtol=1e-12, atol=1e-9), name
    floor = _median(lambda: [_floor(0.3) for _ in range(N_POINTS)]) / N_POINTS
    print(f"load average {os.getloadavg()[0]:.1f}; floor (python call, 20 float ops) {floor * 1e6:.2f} us")
    print(f"{'engine':14s} {'point (us)':>11s} {'wheel.step (us)':>16s} {'batch WHEEL (M pts/s)':>22s}")
    z, one = np.zeros(n), np.ones(n)
    out, lim = np.empty((13, n)), np.empty(n, dtype=bool)
    for name, (fn, mf) in engines.items():
        plain = name == "plain python"
        count = N_POINTS // 10 if plain else N_POINTS
        pt = _median(lambda: [fn(*a) for a in points[:count]]) / count
        model = WheelModel(mf)

        def run_steps() -> None:
            state = WheelState()
            for j, sample in enumerate(samples[:count]):
                step(model, state, sample, 1_000_000 * j)

        st = _median(run_steps) / count
        if name == "AST kernel":
            bt = _median(lambda: ast_mf.evaluate(Fz, kappa, alpha, gamma, 0.0, Vx, outputs=WHEEL_OUTPUTS), 5)
        elif name == "numba":
            bt = _median(lambda: jit.wheel_batch(numba_mf._record, Fz, kappa, alpha, gamma, z, Vx, z + P, z, one,
                                                  out, lim), 5)
        else:
            bt = _median(lambda: solver.solve(plain_mf._p, plain_mf.modes, Fz, kappa, alpha, gamma, z, Vx, z + P,
                                              None, one), 5)
        print(f"{name:14s} {pt * 1e6:11.2f} {st * 1e6:16.2f} {n / bt / 1e6:22.2f}")
    print(f"(budget: wheel.step <= 20 us; batch >= 1 M points/s; math.sin call "
          f"{_median(lambda: [math.sin(0.3) for _ in range(10000)]) / 1e4 * 1e9:.0f} ns)")


if __name__ == "__main__":
    main()
