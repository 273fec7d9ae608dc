"""The parameter term of the fused sigma (`uncertainty.py`, "The parameter term"; `refit.unexcited_sigma`;
the checkpoint's `refit_sigma`): its one-sigma offsets from a fit's held values, the checkpoint entry (kept,
refused when bad), and the served sigma against its closed form, sigma^2 = calibrated^2 + sum_j dF_j^2, in the
batch path and in the node's per-state path."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tyre_node.fit.solve import ParameterFit
from tyre_node.fusion.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tyre_node.fusion.inference import load_fusion
from tyre_node.fusion.refit import refit_forces, refit_mf, unexcited_sigma
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.physics.wheel import WheelInput, WheelModel
from tyre_node.resources import default_tir_path

from _fusion_helpers import (
    Refused,
    check_header_entry,
    random_model_outputs,
    random_operating_points,
    random_relaxed,
    random_tensors,
)

REFIT = {"LMUX": 1.05, "LKY": 0.9}
SIGMA = {"LYKA": 0.8, "LXAL": -0.3}


@pytest.fixture(scope="module")
def model() -> WheelModel:
    return WheelModel(MagicFormula(read_tir(default_tir_path()), use_mode=111))


def _fit(name: str, status: str, estimate: float, std: float, base: float = 1.0) -> ParameterFit:
    return ParameterFit(name, "combined", base, base, std, (base - 2 * std, base + 2 * std), status, estimate=estimate)


def test_the_offset_is_the_rms_error_of_the_base_in_the_estimates_direction_for_unexcited_names_only():
    sigma = unexcited_sigma([_fit("LYKA", "not excited", 1.71, 0.355), _fit("LXAL", "not excited", 0.9, 0.05),
                             _fit("LCY", "not identified", 0.5, 0.2), _fit("LMUX", "fitted", 1.1, 0.01),
                             _fit("LYKA2", "not excited", float("nan"), 0.1),
                             _fit("LVYKA", "not excited", 1.0, 0.0)])   # no offset at all: nothing to add
    assert sigma == pytest.approx({"LYKA": math.hypot(0.71, 0.355), "LXAL": -math.hypot(0.1, 0.05)}, rel=1e-12)
    # kept within the name's bounds (a scaling factor: 0.1-10 around 1)
    assert unexcited_sigma([_fit("LXAL", "not excited", 9.5, 3.0)]) == pytest.approx({"LXAL": 9.0})


def test_the_checkpoint_keeps_the_entry_and_refuses_a_bad_one(tmp_path, model):
    path = tmp_path / "sigma.safetensors"
    save_checkpoint(path, random_tensors(3), (16, 16), {}, refit=REFIT, refit_sigma=SIGMA)
    assert load_checkpoint(path).refit_sigma == SIGMA
    assert load_fusion(path, model).refit_sigma == SIGMA
    for bad, why in (({"LYKA": float("inf")}, "non-finite|invalid refit_sigma"), ({"LMUX": 0.1}, "refit held")):
        with pytest.raises(CheckpointError, match=why):
            save_checkpoint(tmp_path / "bad.safetensors", random_tensors(3), (16, 16), {}, refit=REFIT,
                            refit_sigma=bad)
        assert not (tmp_path / "bad.safetensors").exists()
    with pytest.raises(CheckpointError, match="refit held"):   # without a refit there is no held name
        save_checkpoint(tmp_path / "bad.safetensors", random_tensors(3), (16, 16), {}, refit_sigma=SIGMA)
    with pytest.raises(CheckpointError, match="NOSUCH"):
        save_checkpoint(tmp_path / "n.safetensors", random_tensors(3), (16, 16), {}, refit=REFIT,
                        refit_sigma={"NOSUCH": 0.1})
        load_fusion(tmp_path / "n.safetensors", model)   # the tyre has no such name
    # None: a checkpoint from before the entry
    check_header_entry(path, path.read_bytes(), "refit_sigma",
                       ((None, {}), ('{"LYKA": "x"}', Refused("invalid refit_sigma")),
                        ('{"LYKA": 0.5}', Refused("differs"))),
                       lambda p: load_checkpoint(p).refit_sigma)

def test_the_served_sigma_is_the_calibrated_one_plus_the_parameter_term_in_both_paths(tmp_path, model):
    with_term, without = tmp_path / "with.safetensors", tmp_path / "without.safetensors"
    tensors = random_tensors(5)
    save_checkpoint(with_term, tensors, (16, 16), {}, refit=REFIT, refit_kappa="relaxed", refit_sigma=SIGMA)
    save_checkpoint(without, tensors, (16, 16), {}, refit=REFIT, refit_kappa="relaxed")
    a, b = load_fusion(with_term, model), load_fusion(without, model)
    rng = np.random.default_rng(7)
    op = random_operating_points(rng, 300)
    relaxed = random_relaxed(rng, op)
    pac, bru = random_model_outputs(rng, op)
    fused_a, std_a = a.predict_batch(op, pac, bru, relaxed)
    fused_b, std_b = b.predict_batch(op, pac, bru, relaxed)
    assert np.array_equal(fused_a, fused_b)   # the term widens sigma only
    # the closed form, with the refit MF built here from the tyre and the entries
    tp = model.mf.tp
    served = refit_forces(refit_mf(tp, REFIT), op, relaxed, transient=True)
    term = sum((refit_forces(refit_mf(tp, {**REFIT, n: tp[n] + d}), op, relaxed, transient=True) - served) ** 2
               for n, d in SIGMA.items())
    assert np.any(term[:, 1] > 1.0)   # the names move Fy here: the check has something to see
    np.testing.assert_allclose(std_a[:, [0, 1, 5]] ** 2, std_b[:, [0, 1, 5]] ** 2 + term, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(std_a[:, [2, 3, 4]], std_b[:, [2, 3, 4]])
    # the node's per-state path
    rows = []
    for i in range(0, 300, 7):
        inp = WheelInput(*(float(op[k][i]) for k in ("Fz", "kappa", "alpha", "gamma", "Vx", "P", "phit",
                                                    "road_friction")))
        rows.append((inp, pac[i], bru[i], float(relaxed[i, 0]), float(relaxed[i, 1])))
    fused_many, std_many = a.predict_many(rows)
    np.testing.assert_allclose(np.array(std_many), std_a[::7], rtol=1e-9)
    np.testing.assert_allclose(np.array(fused_many), fused_a[::7], rtol=1e-9, atol=1e-9)


def test_tyre_train_says_what_the_refit_held_and_what_widens_sigma():
    from tyre_node.fusion.refit import RefitOutcome

    line = RefitOutcome({"LMUX": 1.1, "LKX": 1.2}, {"LYKA": "not excited", "LKZC": "not identified"},
                        sigma={"LYKA": 0.794}).summary()
    assert line == ("MF refit: 2 values fitted; held at base: LYKA (not excited), LKZC (not identified); "
                    "in the fused sigma's parameter term: LYKA +0.794")
    assert RefitOutcome({}, {}).summary() == "MF refit: none (the network sits on the base MF)"
