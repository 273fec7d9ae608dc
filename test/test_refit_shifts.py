"""The force shifts in the refit (issue 16; `fit/params.py` PRESETS["shifts"], `fusion/refit.py`).

On real simulator bags (MCAP, replayed through the node's physics) of `tyre eval`'s different tyre (the
PAC2002 file, whose PHX1, PHY1, PVY1 are not zero; the node's tyre has no shifts):
- the `scaling+shifts` refit recovers the plant's shifts, read from its .tir (the independent reference);
- fitted without the lateral manoeuvres, its MF carries Fx into them (below the base MF), where the
  `scaling` refit alone makes Fx worse than the base MF (its LKX, right in braking, exposes the shift the
  node's smaller slip stiffness partly hid); fitted without the longitudinal manoeuvres, Fy into braking.
On a scaling plant (no shifts) the shifts stay at zero and the scaling factors are fitted as before.

The same bags test the rule that fits a value whose base the data reject (`fit/uncertainty.py`, "The base
rejected"): fitted on the pure-slip families only, the other tyre's LXAL (its RBX1 20 against the node's
8.3) is pinned by the lateral manoeuvres' small drive slip, far from 1, and carries Fx into the combined
manoeuvres it never saw; on a scaling plant (LXAL 1) it stays at base.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sensor_msgs.msg")

import tyre_node.fit.uncertainty as fit_uncertainty
from tyre_node.core.profiles import node_physics
from tyre_node.fusion.dataset import SampleSet, load_bag
from tyre_node.fusion.evaluate import PLANTS
from tyre_node.fusion.features import fxfymz
from tyre_node.fusion.refit import DEFAULT_REFIT, fit_refit, refit_forces, refit_mf
from tyre_node.fusion.simbags import write_sim_bag
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir

pytestmark = pytest.mark.timeout(600)  # about 30 s of CPU; the wall time is the shared machine's
LONGITUDINAL = [("braking", 1, "dry"), ("braking", 2, "snow"), ("acceleration", 3, "wet")]
LATERAL = [("step_steer", 4, "dry"), ("slalom", 5, "wet"), ("sine_with_dwell", 6, "snow")]
COMBINED = [("random", 7, "dry"), ("random", 8, "snow")]
SHIFTS = ("PHX1", "PHY1", "PVY1")


def _samples(tmp: Path, plant: str, cells) -> SampleSet:
    model, rules, _, _ = node_physics(None)
    config = PLANTS[plant].config()
    sets = []
    for i, (maneuver, seed, road) in enumerate(cells):
        duration = 8.0 if maneuver == "random" else 4.0
        path = write_sim_bag(tmp / plant, maneuver, duration, seed=seed, road=road, plant=config, internal_rate=500.0)
        sets.append(load_bag(path, model, rules, bag_index=i)[0])
    return SampleSet.concat(sets)


def _rmse(mf, samples: SampleSet, channel: int) -> float:
    predicted = refit_forces(mf, samples.op, samples.relaxed, transient=True)
    return float(np.sqrt(np.mean((predicted[:, channel] - fxfymz(samples.reference)[:, channel]) ** 2)))


@pytest.fixture(scope="module")
def other_tyre(tmp_path_factory) -> dict[str, SampleSet]:
    tmp = tmp_path_factory.mktemp("other_tyre")
    return {name: _samples(tmp, "other_tyre", cells) for name, cells in
            (("longitudinal", LONGITUDINAL), ("lateral", LATERAL), ("combined", COMBINED))}


def test_the_default_refit_fits_the_shifts():
    assert DEFAULT_REFIT == "scaling+shifts"


def test_the_refit_recovers_the_other_tyres_shifts_and_carries_them_across_families(other_tyre):
    model = node_physics(None)[0]
    plant = read_tir(PLANTS["other_tyre"].config().tir_path)
    base = model.mf
    for left_out, channel in (("lateral", 0), ("longitudinal", 1)):   # the family left out, the channel it misses
        train = SampleSet.concat([s for family, s in other_tyre.items() if family != left_out])
        shifts = fit_refit(train, model, "scaling+shifts", seed=0)
        for name in SHIFTS:   # the plant's own values; 15 %: its FNOMIN (4850 N against 4000 N) and load terms
            assert shifts.values[name] == pytest.approx(plant[name], rel=0.15), (left_out, name, shifts.values)
        scaling = fit_refit(train, model, "scaling", seed=0)
        test = other_tyre[left_out]
        with_shifts = _rmse(refit_mf(base.tp, shifts.values, model.use_mode), test, channel)
        without = _rmse(refit_mf(base.tp, scaling.values, model.use_mode), test, channel)
        at_base = _rmse(base, test, channel)
        # measured: lateral left out, Fx 78 N (shifts) / 114 N (scaling) / 104 N (base MF); longitudinal left
        # out, Fy 26 / 63 / 51 N
        assert with_shifts < 0.85 * at_base and with_shifts < 0.75 * without, (left_out, with_shifts, without, at_base)
        assert without > at_base, (left_out, without, at_base)   # the miss the shifts remove


def test_on_a_scaling_plant_the_shifts_stay_zero(tmp_path):
    model = node_physics(None)[0]
    samples = _samples(tmp_path, "scaling", LONGITUDINAL + LATERAL[:1] + COMBINED)
    outcome = fit_refit(samples, model, "scaling+shifts", seed=0)
    truth = PLANTS["scaling"].config().scaling
    for name in ("LMUX", "LKX", "LKY"):
        assert outcome.values[name] == pytest.approx(truth[name], rel=0.02), (name, outcome.values)
    for name, bound in (("PHX1", 1e-4), ("PHY1", 1e-4), ("PVY1", 3e-3)):   # the plant's shifts are 0
        assert abs(outcome.values.get(name, 0.0)) < bound, (name, outcome.values)


def test_a_value_the_data_put_far_from_its_base_is_fitted_though_few_rows_excite_it(other_tyre, monkeypatch):
    model = node_physics(None)[0]
    plant, node = read_tir(PLANTS["other_tyre"].config().tir_path), model.mf.tp
    pure = SampleSet.concat([other_tyre["longitudinal"], other_tyre["lateral"]])
    fitted = fit_refit(pure, model, "scaling+shifts", seed=0)
    # The independent reference: the plant's own weighting Gxa = Fx(kappa, alpha) / Fx(kappa, 0) (Pacejka
    # 4.E50) from its .tir, over the lateral manoeuvres' slips. The node's (LXAL 1) is 0.29 RMS off it;
    # the fitted LXAL (measured 1.86 here, 1.6-2.5 on the suite's folds) must at least halve that.
    error = {lxal: _weighting_error(refit_mf(node, {"LXAL": lxal}, model.use_mode), MagicFormula(plant, model.use_mode))
             for lxal in (1.0, fitted.values.get("LXAL", 1.0))}
    assert error[fitted.values.get("LXAL", 1.0)] < 0.55 * error[1.0], (error, fitted.values, fitted.held)
    # without the rule the excitation floor held it ("not excited": 3.9e-4 of the Fx RMS, the floor 1e-3)
    monkeypatch.setattr(fit_uncertainty, "REJECTION_MARGIN", float("inf"))
    held = fit_refit(pure, model, "scaling+shifts", seed=0)
    assert "LXAL" in held.held, held.values
    combined = other_tyre["combined"]
    with_rule = _rmse(refit_mf(node, fitted.values, model.use_mode), combined, 0)
    without = _rmse(refit_mf(node, held.values, model.use_mode), combined, 0)
    # measured: 346 N against 378 N here (8 s random manoeuvres); 259 N against 315 N on the suite's seed-0 bags
    assert with_rule < 0.95 * without, (with_rule, without)


def test_on_a_scaling_plant_the_combined_slip_factors_stay_at_base(tmp_path):
    model = node_physics(None)[0]
    samples = _samples(tmp_path, "scaling", LONGITUDINAL[:2] + LATERAL[:2])
    outcome = fit_refit(samples, model, "scaling+shifts", seed=0)
    for name in ("LXAL", "LYKA"):   # the plant's are 1: held at base, or fitted within 3 %
        assert outcome.values.get(name, 1.0) == pytest.approx(1.0, abs=0.03), (name, outcome.values)


def _weighting_error(node: MagicFormula, plant: MagicFormula) -> float:
    """RMS difference of the two tyres' Gxa = Fx(kappa, alpha) / Fx(kappa, 0) at a drive slip of 0.002 and
    alpha 0.02-0.12 rad, at FNOMIN of the node's tyre."""
    alpha = np.linspace(0.02, 0.12, 11)

    def weighting(mf: MagicFormula) -> np.ndarray:
        const = {k: np.full(alpha.size, v) for k, v in
                 (("Fz", node.tp["FNOMIN"]), ("kappa", 0.002), ("zero", 0.0), ("Vx", 20.0), ("P", mf.tp["NOMPRES"]),
                  ("mu", 1.0))}
        def fx(a: np.ndarray) -> np.ndarray:
            r = mf.evaluate(const["Fz"], const["kappa"], a, const["zero"], const["zero"], const["Vx"], const["P"],
                            None, const["mu"], outputs=("Fx",))
            return np.asarray(r.Fx, float)
        return fx(alpha) / fx(np.zeros_like(alpha))

    return float(np.sqrt(np.mean((weighting(node) - weighting(plant)) ** 2)))


def test_an_unexcited_name_carries_a_sigma_that_moves_the_force_only_where_the_training_data_were_not(other_tyre):
    """The parameter term of the fused sigma (`uncertainty.py`): fitted on the pure-slip families, LYKA (the
    weighting of Fy by kappa) is "not excited"; its one-sigma offset points the plant's way (its RBY1 10
    against the node's 4.9: a steeper weighting, LYKA > 1) and moves Fy on the combined manoeuvres, not on
    the training bags (measured: 96 N against 2.6 N RMS here; 118 N against 2.8 N on the suite's seed-0 bags)."""
    model = node_physics(None)[0]
    pure = SampleSet.concat([other_tyre["longitudinal"], other_tyre["lateral"]])
    fitted = fit_refit(pure, model, "scaling+shifts", seed=0)
    assert fitted.held.get("LYKA") == "not excited" and fitted.sigma.get("LYKA", 0.0) > 0.2, (fitted.held, fitted.sigma)
    node = model.mf.tp
    served = refit_mf(node, fitted.values, model.use_mode)
    moved = refit_mf(node, {**fitted.values, "LYKA": node["LYKA"] + fitted.sigma["LYKA"]}, model.use_mode)

    def shift(samples: SampleSet) -> float:
        d = refit_forces(moved, samples.op, samples.relaxed, True) - refit_forces(served, samples.op, samples.relaxed,
                                                                                 True)
        return float(np.sqrt(np.mean(d[:, 1] ** 2)))

    assert shift(other_tyre["combined"]) > 10.0 * shift(pure), (shift(other_tyre["combined"]), shift(pure))
