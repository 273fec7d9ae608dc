"""Physics first, network second (issue 16; `fusion/refit.py`): the checkpoint carries the refit MF's
values, the served fusion builds the refit MF from the base tyre and them, and with a zero correction
the fused force is that refit MF at the relaxed slip angle and the kinematic slip ratio (the relaxed
one with `pacejka.transient`, or when the checkpoint's `refit_kappa` says "relaxed"; a checkpoint without
that header entry keeps the kinematic one), checked against an independently built MagicFormula; the node's
per-state path
equals the batch path; a malformed map is refused."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tyre_node.fusion.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tyre_node.fusion.inference import load_fusion
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.physics.wheel import WheelModel
from tyre_node.resources import default_tir_path

from _fusion_helpers import Refused, check_header_entry, random_operating_points, random_relaxed, random_tensors

HIDDEN = (16, 16)
REFIT = {"LMUX": 1.07, "LKY": 0.85, "LTR": 1.2}


@pytest.fixture(scope="module")
def tyre():
    return read_tir(default_tir_path())


def _zero_correction(seed: int) -> dict[str, np.ndarray]:
    """Random tensors whose last layers are zero: correction 0, gain 1 (the fused force is the MF's)."""
    t = random_tensors(seed, HIDDEN)
    for name in ("mlp.4.weight", "mlp.4.bias", "asym.weight", "asym.bias"):
        t[name] = np.zeros_like(t[name])
    t["guard.bounds"] = np.array([50.0, 50.0])  # far outside: the guard does not clip
    return t


def _sample(rng: np.random.Generator, n: int, tyre) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    op = random_operating_points(rng, n)
    op["Fz"] = rng.uniform(1000.0, 6000.0, n)
    op["kappa"], op["alpha"] = rng.uniform(-0.15, 0.15, n), rng.uniform(-0.12, 0.12, n)
    relaxed = random_relaxed(rng, op)
    base = MagicFormula(tyre).evaluate(op["Fz"], op["kappa"], op["alpha"], op["gamma"], op["phit"], op["Vx"],
                                       op["P"], None, op["road_friction"])
    pacejka = np.stack([base.Fx, base.Fy, base.Fz, base.Mx, base.My, base.Mz], axis=1)
    return op, pacejka, pacejka * 0.9, relaxed


class _State:
    """Row i of the operating points as the node's parsed state (attributes)."""

    def __init__(self, op: dict, i: int) -> None:
        for k in op:
            setattr(self, k, float(op[k][i]))


def _assert_per_state_equals_batch(fusion, op, pacejka, brush, relaxed, fused, n: int = 20) -> None:
    """The node's per-state path (`predict_many`) gives the batch path's fused force."""
    many, _ = fusion.predict_many([(_State(op, i), pacejka[i], brush[i], relaxed[i, 0], relaxed[i, 1])
                                   for i in range(n)])
    np.testing.assert_allclose(np.array(many), fused[:n], rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("transient, refit_kappa", [(False, None), (True, None), (False, "relaxed"),
                                                    (True, "kinematic")])
def test_checkpoint_carries_the_refit_and_the_fusion_serves_the_refit_mf(tmp_path, tyre, transient, refit_kappa):
    path = tmp_path / "refit.safetensors"
    extra = {} if refit_kappa is None else {"refit_kappa": refit_kappa}   # None: as a checkpoint before it
    save_checkpoint(path, _zero_correction(1), HIDDEN, {}, refit=REFIT, **extra)
    assert load_checkpoint(path).refit == REFIT
    assert load_checkpoint(path).refit_kappa == (refit_kappa or "kinematic")
    assert json.loads(path.with_suffix(".json").read_text())["mf_refit"] == REFIT
    with pytest.raises(CheckpointError, match="refit Magic Formula"):
        load_fusion(path)  # the refit needs the base tyre
    fusion = load_fusion(path, WheelModel(MagicFormula(tyre), pacejka_transient=transient))
    op, pacejka, brush, relaxed = _sample(np.random.default_rng(2), 200, tyre)
    fused = fusion.fuse_batch(op, pacejka, brush, relaxed)
    # independent: the refit tyre's MF at the node's slips
    at_relaxed = transient or refit_kappa == "relaxed"
    kappa, alpha = (relaxed[:, 0] if at_relaxed else op["kappa"]), relaxed[:, 1]   # kappa or kappa', alpha'
    r = MagicFormula(tyre.with_overrides(**REFIT)).evaluate(op["Fz"], kappa, alpha, op["gamma"],
                                                            op["phit"], op["Vx"], op["P"], None, op["road_friction"])
    np.testing.assert_allclose(fused, np.stack([r.Fx, r.Fy, r.Mz], axis=1), rtol=1e-9, atol=1e-9)
    assert np.abs(fused[:, 0] - pacejka[:, 0]).max() > 50.0  # not the base MF
    _assert_per_state_equals_batch(fusion, op, pacejka, brush, relaxed, fused)  # the compiled point kernel


def test_without_refit_the_fusion_sits_on_the_base_mf(tmp_path, tyre):
    path = tmp_path / "base.safetensors"
    save_checkpoint(path, _zero_correction(3), HIDDEN, {})
    fusion = load_fusion(path)  # no tyre needed
    assert fusion.refit == {}
    op, pacejka, brush, relaxed = _sample(np.random.default_rng(4), 50, tyre)
    np.testing.assert_allclose(fusion.fuse_batch(op, pacejka, brush, relaxed), pacejka[:, [0, 1, 5]], rtol=1e-12)


@pytest.mark.parametrize("refit, match", [
    ({"LMUX": float("nan")}, "non-finite"),
    ({"lmux": 1.0}, "invalid mf_refit"),
    ({"LMUX": 1e12}, "invalid mf_refit"),
])
def test_a_malformed_refit_is_refused_and_nothing_written(tmp_path, refit, match):
    path = tmp_path / "bad.safetensors"
    with pytest.raises(CheckpointError, match=match):
        save_checkpoint(path, _zero_correction(5), HIDDEN, {}, refit=refit)
    assert not path.exists()


def test_a_checkpoint_without_refit_kappa_reads_as_kinematic_and_a_bad_one_is_refused(tmp_path, tyre):
    """Backward compatible: the header of a checkpoint written before `refit_kappa` has no such entry."""
    path = tmp_path / "old.safetensors"
    save_checkpoint(path, _zero_correction(7), HIDDEN, {}, refit=REFIT, refit_kappa="relaxed")
    check_header_entry(path, path.read_bytes(), "refit_kappa",
                       ((None, "kinematic"), ("steady", Refused("invalid refit_kappa"))),
                       lambda p: load_checkpoint(p).refit_kappa)


def test_the_node_refuses_a_checkpoint_of_another_slip_relaxation(tmp_path, tyre):
    """The features carry the relaxed slips: a checkpoint trained on the non-linear relaxation's is served only
    by a wheel model that relaxes that way (and an old one, without the header entry, only by a linear one)."""
    path = tmp_path / "nonlinear.safetensors"
    save_checkpoint(path, _zero_correction(8), HIDDEN, {}, refit=REFIT, relaxation="nonlinear")
    assert json.loads(path.with_suffix(".json").read_text())["relaxation"] == "nonlinear"
    with pytest.raises(CheckpointError, match="set transient.relaxation: nonlinear"):
        load_fusion(path, WheelModel(MagicFormula(tyre)))
    assert load_fusion(path, WheelModel(MagicFormula(tyre), relaxation="nonlinear")).relaxation == "nonlinear"
    old = tmp_path / "old.safetensors"
    save_checkpoint(old, _zero_correction(8), HIDDEN, {}, refit=REFIT)
    with pytest.raises(CheckpointError, match="set transient.relaxation: linear"):
        load_fusion(old, WheelModel(MagicFormula(tyre), relaxation="nonlinear"))


def test_a_refit_naming_a_parameter_the_tyre_lacks_is_refused(tmp_path, tyre):
    path = tmp_path / "unknown.safetensors"
    save_checkpoint(path, _zero_correction(6), HIDDEN, {}, refit={"NOT_A_PARAMETER": 1.0})
    with pytest.raises(CheckpointError, match="does not have"):
        load_fusion(path, WheelModel(MagicFormula(tyre)))


# ------------------------------------------------------------------ the shrinkage towards the physics
def test_fit_shrinkage_keeps_a_correction_that_pays_and_drops_one_that_does_not():
    from tyre_node.fusion.uncertainty import fit_shrinkage

    rng = np.random.default_rng(7)
    n = 4000
    mf = rng.normal(0.0, 1000.0, (n, 3))
    truth = mf + rng.normal(0.0, 200.0, (n, 3))             # the MF misses by 200 N RMS
    variance = rng.uniform(10.0, 1000.0, (n, 3))
    good = truth + rng.normal(0.0, 5.0, (n, 3))             # a correction that hits: keep it (None)
    bad = mf + rng.normal(0.0, 400.0, (n, 3))               # a correction that is noise: drop it (tau 0)
    reference = np.column_stack([truth[:, 0], mf[:, 1], np.full(n, np.nan)])
    mean = np.column_stack([good[:, 0], bad[:, 1], good[:, 2]])
    tau = fit_shrinkage(mf, mean, variance, reference)
    assert tau[0] is None and tau[1] == 0.0 and tau[2] is None   # Mz unmeasured: not shrunk
    # a right correction plus an error that grows with the members' spread: a finite tau beats both ends
    erring = truth + rng.normal(0.0, 1.0, (n, 3)) * np.sqrt(variance) * 3.0
    mean = np.column_stack([erring[:, 0], truth[:, 1], truth[:, 2]])
    tau = fit_shrinkage(mf, mean, variance, truth)
    assert tau[0] is not None and 0.0 < tau[0] < np.inf and tau[1] is None


def test_the_served_fusion_applies_the_shrinkage_alike_in_batch_and_per_state(tmp_path, tyre):
    path = tmp_path / "shrunk.safetensors"
    t = random_tensors(8, HIDDEN)
    t["guard.bounds"] = np.array([50.0, 50.0])
    save_checkpoint(path, t, HIDDEN, {}, shrinkage=(0.0, 150.0, None))
    assert load_checkpoint(path).shrinkage == (0.0, 150.0, None)
    fusion = load_fusion(path)
    free = load_fusion(_unshrunk(tmp_path, t))
    op, pacejka, brush, relaxed = _sample(np.random.default_rng(9), 100, tyre)
    fused, corrected = fusion.fuse_batch(op, pacejka, brush, relaxed), free.fuse_batch(op, pacejka, brush, relaxed)
    np.testing.assert_allclose(fused[:, 0], pacejka[:, 0], rtol=1e-12)           # tau 0: the MF's Fx
    np.testing.assert_allclose(fused[:, 2], corrected[:, 2], rtol=1e-12)         # not shrunk: Mz as before
    moved, full = np.abs(fused[:, 1] - pacejka[:, 1]), np.abs(corrected[:, 1] - pacejka[:, 1])
    assert np.all(moved <= full + 1e-9) and np.any(moved < 0.9 * full)           # Fy part of the way
    _assert_per_state_equals_batch(fusion, op, pacejka, brush, relaxed, fused)
    with pytest.raises(CheckpointError, match="shrinkage"):
        save_checkpoint(tmp_path / "bad.safetensors", t, HIDDEN, {}, shrinkage=(-1.0, None, None))


def _unshrunk(tmp_path, tensors):
    path = tmp_path / "free.safetensors"
    save_checkpoint(path, tensors, HIDDEN, {})
    return path
