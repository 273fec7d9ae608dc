"""Learned fusion figures: the node's per-wake-up call (`LearnedFusion.predict_many`: features, the
folded ensemble, guard, calibrated standard deviation) per state, for 1 and 4 states per call
(one wheel alone, a 4-wheel wake-up), for ensembles of K = 1, 2, 4 and 8 members of the default
width, for K = 4 on a refit MF (one more compiled MF point per state), the same with two unexcited
names in `refit_sigma` (the parameter term of sigma: two more MF points per state) and for the shipped
checkpoint; against a floor measured in the same run (one tiny numpy call). Also the hidden layer's
product three ways (block diagonal, K separate products, stacked matmul), the choice
`inference._FoldedEnsemble` documents. Medians of repeated runs; one core.
"""
from __future__ import annotations

import os
from typing import Callable

import numpy as np

from bench.bench_mf import _median_time
from tyre_node.fusion.checkpoint import Checkpoint, mlp_shapes
from tyre_node.fusion.features import FEATURES
from tyre_node.fusion.inference import LearnedFusion, load_fusion
from tyre_node.physics.wheel import WheelModel
from tyre_node.resources import default_tir_path, package_share

HIDDEN = (32, 32)


class _Input:
    """A parsed state (the attributes `predict_many` reads)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.Fz, self.kappa, self.alpha = rng.uniform(1000, 7000), rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2)
        self.gamma, self.Vx, self.P, self.phit, self.road_friction = 0.0, 20.0, 2.2e5, 0.0, rng.uniform(0.3, 1.0)


def _per_call_us(fn: Callable[[], object], calls: int = 2000, repeats: int = 7) -> float:
    """Median CPU microseconds per call (`bench_mf`'s timer)."""
    return 1e6 * _median_time(fn, repeats=repeats, number=calls)


def random_fusion(members: int, seed: int = 0, refit_model: object = None,
                  refit_sigma: dict[str, float] | None = None) -> LearnedFusion:
    """Random weights; with `refit_model` (a WheelModel) the checkpoint carries a refit MF too, so each
    state costs one more compiled MF point (`refit.py`), and one more per name of `refit_sigma`."""
    rng = np.random.default_rng(seed)
    t = {k: rng.normal(0, 0.3, s) for k, s in mlp_shapes(HIDDEN, members).items()}
    t.update({"norm.center": np.zeros(len(FEATURES)), "norm.scale": np.ones(len(FEATURES)),
              "tyre.constants": np.array([4000.0, 0.3, 2.2e5]), "guard.bounds": np.array([1.5, 0.1]),
              "calibration.std": np.tile([2.0, 20.0], (6, 1))})
    if refit_model is None:
        return LearnedFusion(Checkpoint(None, t, HIDDEN, ""))
    return LearnedFusion(Checkpoint(None, t, HIDDEN, "", refit={"LMUX": 1.05, "LKY": 0.9, "LTR": 1.1},
                                    refit_sigma=refit_sigma or {}), refit_model)


def _samples(n: int) -> list:
    rng = np.random.default_rng(n)
    out = []
    for _ in range(n):
        inp = _Input(rng)
        pac = tuple(rng.normal(0, 2000, 6))
        out.append((inp, pac, pac, inp.kappa * 0.8, inp.alpha * 0.8))
    return out


def hidden_layer_variants(members: int, rows: int = 16) -> dict[str, float]:
    """us per call of the hidden layer's product, (rows, K(H+1)) activations, three ways."""
    rng = np.random.default_rng(1)
    h = HIDDEN[0] + 1
    blocks = [rng.normal(size=(h, h)) for _ in range(members)]
    diagonal = np.zeros((members * h, members * h))
    for k, b in enumerate(blocks):
        diagonal[k * h:(k + 1) * h, k * h:(k + 1) * h] = b
    stacked = np.stack(blocks)
    x = rng.normal(size=(rows, members * h))
    xs = np.ascontiguousarray(x.reshape(rows, members, h).transpose(1, 0, 2))
    return {"block diagonal (one dot)": _per_call_us(lambda: x.dot(diagonal)),
            "K separate dots": _per_call_us(lambda: [xs[k].dot(blocks[k]) for k in range(members)]),
            "stacked matmul": _per_call_us(lambda: np.matmul(xs, stacked))}


def main() -> None:
    print(f"machine: {os.cpu_count()} cores, 1-min load average {os.getloadavg()[0]:.2f} (figures scale with "
          "it; compare the x-floor ratios)")
    small = np.ones(4)
    floor = _per_call_us(lambda: small.dot(small), calls=20000)
    print(f"floor: one tiny numpy call (4-vector dot) {floor:.2f} us")
    from tyre_node.core.profiles import node_physics

    wheel_model = WheelModel.from_tir(default_tir_path())   # the random checkpoints' (linear) relaxation
    # the shipped checkpoint was trained on the default profile's relaxation, and is refused by another
    shipped = load_fusion(package_share() / "config" / "fusion" / "default.safetensors", node_physics(None)[0])
    fusions = [(f"K = {k} members", random_fusion(k)) for k in (1, 2, 4, 8)]
    fusions.append(("K = 4 members + refit MF", random_fusion(4, refit_model=wheel_model)))
    fusions.append(("  + 2 unexcited names", random_fusion(4, refit_model=wheel_model,
                                                          refit_sigma={"LYKA": 0.8, "LXAL": 0.5})))
    fusions.append((f"shipped default (K = {shipped.members})", shipped))
    print("predict_many (fused force + std), median us per state:")
    for label, fusion in fusions:
        costs = []
        for n in (1, 4):
            batch = _samples(n)
            costs.append(_per_call_us(lambda b=batch, f=fusion: f.predict_many(b)) / n)
        print(f"  {label:28s} 1 state/call {costs[0]:7.1f} us   4 states/call {costs[1]:7.1f} us per state "
              f"({costs[1] / floor:5.1f} x floor)")
    for k in (4, 8):
        print(f"hidden layer product, K = {k}, 16 rows (a 4-wheel wake-up x 4 mirrors), median us per call:")
        for name, us in hidden_layer_variants(k).items():
            print(f"  {name:28s} {us:7.2f} us")


if __name__ == "__main__":
    main()
