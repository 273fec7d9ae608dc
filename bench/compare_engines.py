"""The MF hot path, three engines side by side (issue 17): run ``python -m bench.compare_engines REV``.

REV is a commit that still has the AST-rewriting kernel (e.g. 5a9fcdc, before issue 17 replaced it);
it is checked out into a temporary git worktree and imported from there in a child interpreter,
while the numba kernel and the plain path (the equation functions run by CPython on python floats)
come from this checkout. The three legs run interleaved, REPEATS times each, on the same seeded
random points; each leg reports CPU time (process_time) per call for the point with WHEEL_OUTPUTS
and for `wheel.step` (MF + relaxation + brush, one wheel, MF 6.1 combined slip), and the batch with
WHEEL_OUTPUTS over 1e5 points in M points/s. Medians over the repeats are printed.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REPEATS = 3

_LEG = r'''
import json, sys, time
import numpy as np
from tyre_node.physics.mf import WHEEL_OUTPUTS, MagicFormula, OUTPUT_COLUMNS, result_type, solver
from tyre_node.physics.tir import read_tir
from tyre_node.physics.wheel import WheelInput, WheelModel, WheelState, step
engine, tyre = sys.argv[1], sys.argv[2]
tp = read_tir(tyre)
keep = [OUTPUT_COLUMNS.index(c) if c != "limited" else len(OUTPUT_COLUMNS) for c in
        ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "Kxk", "Kya", "2a", "mux", "muy", "sigmax", "sigmay", "limited")]
Result = result_type(WHEEL_OUTPUTS)

class Plain(MagicFormula):
    def evaluate_point(self, Fz, kappa, alpha, gamma=0.0, phit=0.0, Vx=None, P=None, omega=None,
                       road_friction=1.0, outputs=None):
        with np.errstate(all="ignore"):
            r = solver.solve(self._p, self.modes, Fz, kappa, alpha, gamma, phit, Vx, P, omega, road_friction)
        return tuple.__new__(Result, [r[i] for i in keep])

mf = Plain(tp, 111) if engine == "plain" else MagicFormula(tp, 111)
rng = np.random.default_rng(0)
n = 100_000
Fz, kappa = rng.uniform(0.3, 1.6, n) * tp["FNOMIN"], rng.uniform(-0.3, 0.3, n)
alpha, gamma, Vx = rng.uniform(-0.25, 0.25, n), rng.uniform(-0.05, 0.05, n), rng.uniform(5.0, 40.0, n)
count = 100 if engine == "plain" else 2000
points = [(float(Fz[i]), float(kappa[i]), float(alpha[i]), float(gamma[i]), 0.0, float(Vx[i]), tp["INFLPRES"])
          for i in range(count)]
fn = mf.evaluate_point if engine == "plain" else mf.point_kernel(WHEEL_OUTPUTS)
fn(*points[0])
model = WheelModel(mf)
samples = [WheelInput(Fz=a[0], kappa=a[1], alpha=a[2], gamma=a[3], Vx=a[5]) for a in points]

def cpu(f, repeats=5):
    times = []
    for _ in range(repeats):
        t = time.process_time(); f(); times.append(time.process_time() - t)
    return sorted(times)[len(times) // 2]

def steps():
    state = WheelState()
    for j, s in enumerate(samples):
        step(model, state, s, 1_000_000 * j)

point = cpu(lambda: [fn(*a) for a in points]) / count
wheel = cpu(steps) / count
mf.evaluate(Fz[:10], kappa[:10], alpha[:10], gamma[:10], 0.0, Vx[:10], outputs=WHEEL_OUTPUTS)
if engine == "plain":
    batch = cpu(lambda: solver.solve(mf._p, mf.modes, Fz, kappa, alpha, gamma, 0.0, Vx, tp["INFLPRES"], None, 1.0), 3)
else:
    batch = cpu(lambda: mf.evaluate(Fz, kappa, alpha, gamma, 0.0, Vx, outputs=WHEEL_OUTPUTS), 3)
print(json.dumps({"point_us": point * 1e6, "step_us": wheel * 1e6, "batch_Mps": n / batch / 1e6,
                  "Fx": float(fn(*points[1])[0])}))
'''


def _leg(engine: str, path: Path) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(path), "OPENBLAS_NUM_THREADS": "1"}
    tyre = str(REPO / "config" / "tyres" / "MagicFormula61_Paramerters.tir")
    out = subprocess.run([sys.executable, "-c", _LEG, engine, tyre], env=env, cwd=path, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(rev: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "ast"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(old), rev], check=True,
                       capture_output=True)
        try:
            legs = {"AST kernel": ("ast", old), "numba": ("numba", REPO), "plain python": ("plain", REPO)}
            results: dict[str, list[dict[str, float]]] = {name: [] for name in legs}
            for _ in range(REPEATS):
                for name, (engine, path) in legs.items():
                    results[name].append(_leg(engine, path))
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(old)], check=True)
    fx = {name: r[0]["Fx"] for name, r in results.items()}
    assert max(fx.values()) - min(fx.values()) <= 1e-9 * max(abs(v) for v in fx.values()), fx
    print(f"MF 6.1 combined slip, use mode 111; {REPEATS} interleaved repeats, medians of CPU time; "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"  {'engine':13s} {'point WHEEL (us)':>17s} {'wheel.step (us)':>16s} {'batch WHEEL (M/s)':>18s}")
    for name, runs in results.items():
        med = {k: statistics.median(r[k] for r in runs) for k in ("point_us", "step_us", "batch_Mps")}
        print(f"  {name:13s} {med['point_us']:17.2f} {med['step_us']:16.2f} {med['batch_Mps']:18.2f}")
    print("  budgets: wheel.step <= 20 us; batch >= 1 M points/s (the plain row's batch computes all outputs)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "5a9fcdc")
