"""Issue 16 item 5: the generalisation suite at its small size, through `tyre eval` (real simulator
bags as MCAP, the node's physics, the real trainer). The folds really hold out what they say, every
bag is tested once per kind of cross-validation, the figures follow from the definitions (checked by
recomputation), the different-tyre plant has non-zero shifts, and the report shows per-bag and
pooled accuracy, every model (the refit MF alone among them), and where the fusion loses."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from tyre_node.fusion.evaluate import (
    PLANTS,
    SIZES,
    TRANSIENT_LAG,
    error_by_regime,
    excess_rmse,
    fold_metrics,
    fold_ratios,
    transient_states,
)

torch.set_num_threads(1)


def test_fold_metrics_against_a_direct_recomputation():
    rng = np.random.default_rng(0)
    ref = rng.normal(0, 1000, (600, 3))
    ref[:, 2] /= 50
    bag = np.repeat([0, 1, 2], 200)
    noise = {"Fx": 25.0, "Fy": 25.0, "Mz": 2.0}
    preds = {m: ref + rng.normal(0, s, ref.shape) * [1, 1, 0.05]
             for m, s in (("pacejka", 80), ("brush", 120), ("linear", 90), ("sigmoid", 100), ("fused", 30))}
    preds["fused"][:, 2] = ref[:, 2] + 1.0   # below the floor: sqrt(1 - 4) -> 0
    m = fold_metrics(preds, ref, bag, noise)
    for model, p in preds.items():
        for i, ch in enumerate(("Fx", "Fy", "Mz")):
            rmse = math.sqrt(np.mean((p[:, i] - ref[:, i]) ** 2))
            assert m[model][ch]["rmse"] == pytest.approx(rmse, rel=1e-12)
            assert m[model][ch]["excess_rmse"] == pytest.approx(math.sqrt(max(rmse**2 - noise[ch]**2, 0)), rel=1e-12)
            per_bag = []
            for b in range(3):
                a, e = ref[bag == b, i], p[bag == b, i] - ref[bag == b, i]
                used = np.abs(a) > 0.05 * np.abs(a).max()
                per_bag.append(100 * np.mean(1 - np.abs(e[used]) / np.abs(a[used])))
            assert m[model][ch]["accuracy_per_bag"] == pytest.approx(np.mean(per_bag), rel=1e-12)
    assert m["fused"]["Mz"]["excess_rmse"] == 0.0
    r = fold_ratios(m, noise)
    assert r["Fx"]["best_single"] == "pacejka"
    expected = m["fused"]["Fx"]["excess_rmse"] / m["pacejka"]["Fx"]["excess_rmse"]
    assert r["Fx"]["vs_best_single"] == pytest.approx(expected)
    assert r["Fx"]["counts"] and r["Fx"]["passes"]
    assert excess_rmse(3.0, 5.0) == 0.0 and excess_rmse(5.0, 3.0) == 4.0


def test_error_by_regime_splits_the_squared_error_by_the_relaxation_lag():
    rng = np.random.default_rng(1)
    n = 1000
    kappa = rng.uniform(-0.2, 0.2, n)
    alpha = rng.uniform(-0.1, 0.1, n)
    relaxed = np.column_stack([kappa, alpha])
    relaxed[:100, 0] += 2 * TRANSIENT_LAG            # a longitudinal transient in the first 100 states
    relaxed[900:, 1] = np.arctan(np.tan(alpha[900:]) - 2 * TRANSIENT_LAG)   # a lateral one in the last 100
    fast = transient_states({"kappa": kappa, "alpha": alpha}, relaxed)
    assert fast[:, 0].sum() == 100 and fast[:100, 0].all()
    assert fast[:, 1].sum() == fast[:, 2].sum() == 100 and fast[900:, 1].all() and fast[900:, 2].all()
    ref = rng.normal(0, 1000, (n, 3))
    err = rng.normal(0, 10, (n, 3))
    err[:100, 0] *= 30                                # the transient Fx error dominates
    preds = {"pacejka": ref + err, "refit": ref + err / 2, "fused": ref + err / 4, "brush": ref}
    r = error_by_regime(preds, ref, fast)
    assert set(r) == {"pacejka", "refit", "fused"}
    for model, scale in (("pacejka", 1.0), ("refit", 0.5), ("fused", 0.25)):
        e2 = (err[:, 0] * scale) ** 2
        fx = r[model]["Fx"]
        assert fx["transient_share"] == pytest.approx(0.1)
        assert fx["transient_sse_share"] == pytest.approx(e2[:100].sum() / e2.sum(), rel=1e-12)
        assert fx["rmse_transient"] == pytest.approx(math.sqrt(e2[:100].mean()), rel=1e-12)
        assert fx["rmse_steady"] == pytest.approx(math.sqrt(e2[100:].mean()), rel=1e-12)
    assert r["pacejka"]["Fx"]["transient_sse_share"] > 0.9


def test_the_different_tyre_has_shifts():
    from tyre_node.physics.tir import read_tir
    from tyre_node.resources import package_share

    tir = read_tir(package_share() / "config" / "tyres" / PLANTS["other_tyre"].tir)
    for name in ("PHX1", "PHY1", "PVY1", "PVY3", "QHZ1"):
        assert float(tir[name]) != 0.0, name


@pytest.mark.timeout(240)
def test_small_suite_through_the_cli(tmp_path, capsys):
    pytest.importorskip("sensor_msgs.msg")
    from tyre_node.cli.main import main

    out = tmp_path / "eval"
    assert main(["eval", "--size", "small", "-o", str(out), "--quiet"]) == 0
    assert "folds in" in capsys.readouterr().out
    data = json.loads((out / "eval.json").read_text())
    size = SIZES["small"]
    n_bags = sum(len(c) for c in size.families.values()) * len(size.roads)
    assert len(data["folds"]) == len(size.plants) * (len(size.families) + len(size.roads))
    for plant in size.plants:
        for kind, keys in (("family", size.families), ("road", size.roads)):
            folds = [f for f in data["folds"] if f["plant"] == plant and f["kind"] == kind]
            assert sorted(f["left_out"] for f in folds) == sorted(keys)
            tested = [b for f in folds for b in f["test_bags"]]
            assert len(tested) == len(set(tested)) == n_bags            # each bag tested exactly once
            for f in folds:
                assert not set(f["test_bags"]) & set(f["train_bags"])  # held out means held out
                if kind == "road":
                    assert all(f"_{f['left_out']}_" in b for b in f["test_bags"])
            pooled = next(o for o in data["overall"] if o["plant"] == plant and o["kind"] == kind)
            assert pooled["samples"] == sum(f["samples"] for f in folds)
    for f in data["folds"]:
        for ch in ("Fx", "Fy", "Mz"):
            sigma = data["noise"][f["plant"]][ch]
            for model in ("pacejka", "brush", "linear", "sigmoid", "refit", "fused"):
                m = f["metrics"][model][ch]
                assert m["excess_rmse"] == pytest.approx(math.sqrt(max(m["rmse"] ** 2 - sigma ** 2, 0.0)))
                assert m["accuracy_per_bag"] is not None and m["accuracy_pooled"] is not None
            r = f["ratios"][ch]
            best = min(f["metrics"]["pacejka"][ch]["excess_rmse"], f["metrics"]["brush"][ch]["excess_rmse"])
            assert r["best_single_excess"] == best
            # the refit MF alone is compared, not a best-single candidate (the goal's denominator stays)
            refit = f["metrics"]["refit"][ch]
            assert r["best_single"] in ("pacejka", "brush")
            if best > 0:
                assert r["refit_vs_best_single"] == pytest.approx(refit["excess_rmse"] / best)
            if refit["excess_rmse"] > 0:
                assert r["vs_refit"] == pytest.approx(f["metrics"]["fused"][ch]["excess_rmse"] / refit["excess_rmse"])
        for model, per in f["regimes"].items():   # the split recombines to the fold's RMSE
            for ch, g in per.items():
                share, fast, steady = g["transient_share"], g["rmse_transient"] or 0.0, g["rmse_steady"] or 0.0
                assert share * fast ** 2 + (1 - share) * steady ** 2 == pytest.approx(
                    f["metrics"][model][ch]["rmse"] ** 2, rel=1e-9)
    # the lateral-family fold of the different tyre exercises its offsets: the MF misses them there
    lateral = next(f for f in data["folds"] if f["plant"] == "other_tyre" and f["left_out"] == "lateral")
    assert lateral["metrics"]["pacejka"]["Fy"]["excess_rmse"] > 2 * data["noise"]["other_tyre"]["Fy"]
    report = (out / "eval.md").read_text()
    assert "## Where the error lives: transient against steady states" in report
    assert "## Where the fusion loses" in report and "## Where the fusion wins" in report
    assert "accuracy per bag (%)" in report and "accuracy pooled (%)" in report
    for model in ("pacejka", "brush", "linear", "sigmoid", "refit", "fused"):
        assert f"| {model} |" in report
    assert "| fused / refit |" in report
    assert (out / "eval_ratios.png").stat().st_size > 10_000
    # unknown road friction (item 3): every fold is also scored on copies of its test bags without the
    # channel (trained on none of them by default), and there the served fused force is the MF's
    hidden = data["hidden_friction"]
    assert len(hidden) == len(data["folds"]) + len(data["overall"])
    for f in hidden:
        assert all(b.endswith("(no road_friction)") for b in f["test_bags"])
        assert not [b for b in f["train_bags"] if b.endswith("(no road_friction)")]
        for ch in ("Fx", "Fy", "Mz"):
            assert f["metrics"]["fused"][ch]["rmse"] == f["metrics"]["pacejka"][ch]["rmse"]
            assert f["metrics"]["learned_unguarded"][ch]["rmse"] > 0
            assert f["ratios"][ch]["passes_unknown_mu"]
    assert "## Unknown road friction" in report
    assert data["command"].startswith("tyre eval --size small")
