"""The fused path's relaxation scale (`fusion/relaxation_scale.py`): the wheel evaluator's scaled relaxation
against its closed form, the node's second slip state against the trainer's replay, the checkpoint's
`relaxation_scale` entry, and the fit recovering a plant's known scale."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tyre_node.fusion.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tyre_node.fusion.dataset import SampleSet, with_fusion_slips
from tyre_node.fusion.inference import load_fusion
from tyre_node.fusion.relaxation_scale import HALF_STEP, SCALE_GRID, fit_relaxation_scale
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.physics.wheel import WheelInput, WheelModel, WheelState, replay, step
from tyre_node.resources import default_tir_path

from _fusion_helpers import Refused, check_header_entry, random_tensors

MS = 1_000_000


@pytest.fixture(scope="module")
def mf() -> MagicFormula:
    return MagicFormula(read_tir(default_tir_path()), use_mode=111)


def test_a_scaled_relaxation_is_the_closed_form_at_the_scaled_length(mf):
    """Linear relaxation of a held slip step u at constant Vx: x_n = u (1 - exp(-Vx t_n / (s sigma0)))."""
    n, vx, u = 80, 15.0, 1e-4
    model = WheelModel(mf, relaxation_scale=(2.5, 0.6))
    state = WheelState()
    out = [step(model, state, WheelInput(Fz=4000.0, kappa=0.0 if k == 0 else u, alpha=0.0 if k == 0 else -u, Vx=vx),
                10**9 + 10 * MS * k) for k in range(n)]
    r = mf.evaluate_point(4000.0, u, -u, 0.0, 0.0, vx, mf.tp["INFLPRES"])
    t = 0.01 * np.arange(n)
    np.testing.assert_allclose([o.kappa_relaxed for o in out][1:], (u * -np.expm1(-vx * t / (2.5 * abs(r.sigmax))))[1:],
                               rtol=1e-9)
    np.testing.assert_allclose(np.tan([o.alpha_relaxed for o in out])[1:],
                               (np.tan(-u) * -np.expm1(-vx * t / (0.6 * abs(r.sigmay))))[1:], rtol=1e-9)
    for bad in ((0.0, 1.0), (1.0, float("nan")), (1.0,)):
        with pytest.raises(ValueError, match="relaxation_scale"):
            WheelModel(mf, relaxation_scale=bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("relaxation", ["linear", "nonlinear"])
def test_the_fused_paths_second_slip_state_is_the_replay_at_its_scale(mf, relaxation):
    """What the node carries for the fused force (`step`'s fusion_model) is what the trainer replays
    (`replay` of the scaled model), while the wheel's own outputs stay those of the unscaled model."""
    rng = np.random.default_rng(7)
    n = 1200
    kappa = np.clip(np.cumsum(0.01 * rng.standard_normal(n)), -0.5, 0.5)
    alpha = np.clip(np.cumsum(0.01 * rng.standard_normal(n)), -0.3, 0.3)
    fz, vx = 4000 + 800 * rng.standard_normal(n), np.abs(12 + 6 * rng.standard_normal(n))
    stamps = 10**12 + np.cumsum(rng.integers(1, 4 * MS, n))
    stamps[600:] += 10**9  # a gap beyond max_gap: both states restart
    model = WheelModel(mf, relaxation=relaxation)
    fusion_model = dataclasses.replace(model, relaxation_scale=(2.0, 0.8))
    alone, both = WheelState(), WheelState()
    inputs = [WheelInput(Fz=float(f), kappa=float(k), alpha=float(a), Vx=float(v))
              for f, k, a, v in zip(fz, kappa, alpha, vx, strict=True)]
    plain = [step(model, alone, i, int(t)) for i, t in zip(inputs, stamps, strict=True)]
    served = [step(model, both, i, int(t), fusion_model) for i, t in zip(inputs, stamps, strict=True)]
    assert [o[:6] for o in plain] == [o[:6] for o in served]   # force/pacejka, force/brush, slips: unchanged
    assert all(o.fusion_slips == (o.kappa_relaxed, o.alpha_relaxed) for o in plain)
    trainer = replay(fusion_model, {"Fz": fz, "kappa": kappa, "alpha": alpha, "Vx": vx}, stamps)
    np.testing.assert_allclose([o.fusion_slips[0] for o in served], trainer.kappa_relaxed, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose([o.fusion_slips[1] for o in served], trainer.alpha_relaxed, rtol=1e-12, atol=1e-15)
    assert np.max(np.abs(trainer.kappa_relaxed - np.array([o.kappa_relaxed for o in plain]))) > 1e-3


def test_the_checkpoint_carries_the_scale_and_an_old_or_bad_one_is_handled(tmp_path, mf):
    path = tmp_path / "scaled.safetensors"
    save_checkpoint(path, random_tensors(3), (16, 16), {}, relaxation_scale=(2.25, 0.9))
    assert load_checkpoint(path).relaxation_scale == (2.25, 0.9)
    fusion = load_fusion(path, WheelModel(mf))
    assert fusion.fusion_model.relaxation_scale == (2.25, 0.9) and fusion.fusion_model.mf is mf
    with pytest.raises(CheckpointError, match="wheel model"):
        load_fusion(path)   # it cannot know the tyre's relaxation lengths
    with pytest.raises(CheckpointError, match="relaxation_scale"):
        save_checkpoint(tmp_path / "wild.safetensors", random_tensors(3), (16, 16), {}, relaxation_scale=(40.0, 1.0))
    assert not (tmp_path / "wild.safetensors").exists()
    # None: a checkpoint from before the entry; it is then served on the node's own slips (fusion_model None)
    check_header_entry(path, path.read_bytes(), "relaxation_scale",
                       ((None, ((1.0, 1.0), None)), ("[1.0]", Refused("invalid relaxation_scale")),
                        ("[2.0, 0.9]", Refused("differs"))),
                       lambda p: (load_checkpoint(p).relaxation_scale, load_fusion(p, WheelModel(mf)).fusion_model))


def _samples(model: WheelModel, true_scale: tuple[float, float], seed: int) -> SampleSet:
    """Four wheel streams of a braking-and-steering random walk at 100 Hz; the reference is the Magic Formula
    at the slips relaxed with `true_scale` plus 25 N of noise; every second state has no reference (dropped, as
    `load_bag` drops them), so the replay has to carry the state over the unpaired ones."""
    rng = np.random.default_rng(seed)
    plant = dataclasses.replace(model, relaxation_scale=true_scale, pacejka_transient=True)
    parts = []
    for stream in range(4):
        n = 1500
        inputs = {"Fz": np.clip(4000 + 600 * rng.standard_normal(n), 1500, 7000),
                  "kappa": np.clip(np.cumsum(0.004 * rng.standard_normal(n)), -0.25, 0.25),
                  "alpha": np.clip(np.cumsum(0.003 * rng.standard_normal(n)), -0.15, 0.15),
                  "gamma": np.zeros(n), "Vx": np.clip(15 + np.cumsum(0.05 * rng.standard_normal(n)), 5, 30),
                  "P": np.full(n, model.default_pressure), "phit": np.zeros(n), "road_friction": np.ones(n)}
        stamps = 10**12 + 10 * MS * np.arange(n, dtype=np.int64)
        node, truth = replay(model, inputs, stamps), replay(plant, inputs, stamps)
        reference = truth.pacejka + rng.normal(0.0, 25.0, truth.pacejka.shape)
        rows = np.arange(0, n, 2)
        parts.append(SampleSet({k: v[rows] for k, v in inputs.items()}, node.pacejka[rows], node.brush[rows],
                               np.column_stack([node.kappa_relaxed, node.alpha_relaxed])[rows], reference[rows],
                               stamps[rows], np.zeros(len(rows), np.int64), [f"synthetic:{stream}"],
                               np.zeros(len(rows), np.int64), [(stamps, inputs)], rows))
    return SampleSet.concat(parts)


def test_the_fit_recovers_a_plants_relaxation_scale(mf):
    """Off the coarse grid in both directions: s_kappa = 2^(11/8) (the different tyre's is ~2.6), s_alpha =
    2^(-3/8); recovered exactly on the refined grid, and the training RMSE falls to the noise (25 N)."""
    model = WheelModel(mf, relaxation="nonlinear")
    true_scale = (2.0 ** (11 / 8), 2.0 ** (-3 / 8))
    assert not any(np.isclose(s, SCALE_GRID).any() for s in true_scale)
    assert np.isclose(SCALE_GRID[1] / SCALE_GRID[0], HALF_STEP ** 2)
    samples = _samples(model, true_scale, seed=1)
    outcome = fit_relaxation_scale(samples, model, mf, transient=True)
    np.testing.assert_allclose(outcome.scale, true_scale, rtol=1e-12)
    for ch in ("Fx", "Fy"):
        unit, fitted = outcome.rmse[ch]
        assert fitted < 26.0 and unit > 1.25 * fitted, (ch, outcome.rmse)   # to the noise; the lag was more
    # the fused path then sees the plant's slips, replayed over the unpaired states too
    served = with_fusion_slips(samples, dataclasses.replace(model, relaxation_scale=outcome.scale))
    stamps, inputs = samples.stream_inputs[0]
    whole = replay(dataclasses.replace(model, relaxation_scale=true_scale), inputs, stamps)  # every state of stream 0
    first = samples.stream == 0
    np.testing.assert_allclose(served.relaxed[first, 0], whole.kappa_relaxed[samples.position[first]], rtol=1e-9,
                               atol=1e-12)
    assert np.max(np.abs(served.relaxed - samples.relaxed)) > 1e-3


def test_the_fit_keeps_the_tyres_lengths_for_a_plant_that_has_them_and_for_unmeasured_channels(mf):
    model = WheelModel(mf, relaxation="nonlinear")
    samples = _samples(model, (1.0, 1.0), seed=2)
    assert fit_relaxation_scale(samples, model, mf, transient=True).scale == (1.0, 1.0)
    off = _samples(model, (2.0, 0.5), seed=3)
    assert fit_relaxation_scale(off, model, mf, transient=True, unmeasured=("Fx",)).scale == (1.0, 0.5)
    assert fit_relaxation_scale(off, model, mf, transient=True, unmeasured=("Fy",)).scale[1] == 1.0
