"""The `relaxation` preset of `tyre fit` on transient simulator bags whose plant relaxes differently
from the node's tyre: the plant runs the default .tir with other carcass stiffnesses
(LONGITUDINAL_STIFFNESS, LATERAL_STIFFNESS; MF 6.1 sigma = K/C, Besselink 2010 eq. 19), so its
relaxation lengths are 2x (softer carcass) or 0.5x (stiffer) the node's, and nothing else differs.

The fit must move LATERAL_STIFFNESS the right way, to within 15 % of the plant's value (not exactly:
the plant's relaxation length shrinks in sliding, chord form, `sim/plant.py`; the node's default
non-linear relaxation has the same class but not the same steps, and its linear one does not shrink:
-5 % and +8 % measured with the first, +5 % and +13 % with the second), and cut the
held-out transient (sine with dwell) Fy RMSE to <= 0.6x the base file's. Longitudinal slip changes
slowly in these manoeuvres (sigma_kappa / Vx ~ 10 ms): with the linear relaxation LONGITUDINAL_STIFFNESS
is reported as not fitted and not moved; with the default non-linear one (chord length, inputs ramped
between samples) the softer plant's is identified (2026-12-18: 230 kN against the plant's 200 kN, base
400 kN, held-out Fx unchanged). So it is either held at base, or moved towards the plant's and not past it.

The stiffer plant has relaxation times of 1.5-3 samples at 100 Hz: its bags are recorded at 500 Hz
(at 100 and 200 Hz the fit still moves LATERAL_STIFFNESS the right way, but 22-26 % past the plant's
value, measured; at 500 Hz 13 %).
"""
from __future__ import annotations

import json

import pytest

pytest.importorskip("sensor_msgs.msg")

from tyre_node.cli.main import main
from tyre_node.fit.tirwrite import render
from tyre_node.fusion.simbags import SimBagSpec, write_sim_bags
from tyre_node.physics.tir import read_tir
from tyre_node.resources import default_tir_path
from tyre_node.sim.plant import PlantConfig

pytestmark = pytest.mark.timeout(600)
BASE = default_tir_path()
TRAIN = (("slalom", None, 1), ("step_steer", None, 3), ("braking", None, 5), ("random", 10.0, 7))
HELD_OUT = (("sine_with_dwell", None, 101),)


@pytest.mark.parametrize("stiffness, rate, max_samples", [
    (0.5, 100.0, 8000),    # softer carcass: relaxation lengths twice the node's
    (2.0, 500.0, 30000),   # stiffer: half the node's
], ids=["longer", "shorter"])
def test_relaxation_preset_moves_the_carcass_stiffness_and_lowers_the_transient_error(
        tmp_path, stiffness, rate, max_samples):
    base = read_tir(BASE)
    true = {"LONGITUDINAL_STIFFNESS": stiffness * base["LONGITUDINAL_STIFFNESS"],
            "LATERAL_STIFFNESS": stiffness * base["LATERAL_STIFFNESS"]}
    plant_tir = tmp_path / "plant.tir"
    plant_tir.write_bytes(render(BASE.read_bytes(), true, base, ["plant of test_fit_relaxation"]))
    plant = PlantConfig(tir_path=str(plant_tir), scaling={})
    train = write_sim_bags(tmp_path / "train", [SimBagSpec(m, d, s, "dry", rate) for m, d, s in TRAIN],
                           internal_rate=500.0, plant=plant)
    val = write_sim_bags(tmp_path / "val", [SimBagSpec(m, d, s, "dry", rate) for m, d, s in HELD_OUT],
                         internal_rate=500.0, plant=plant)
    out = tmp_path / "out" / "relaxed.tir"
    code = main(["fit", *map(str, train), "--val", *map(str, val), "--tir", str(BASE), "--params", "relaxation",
                 "-o", str(out), "--max-samples", str(max_samples), "--no-report", "--quiet"])
    assert code == 0
    summary = json.loads(out.with_suffix(".json").read_text())
    rows = {p["name"]: p for p in summary["parameters"]}

    lateral = rows["LATERAL_STIFFNESS"]
    assert lateral["status"] == "fitted", lateral
    assert (lateral["value"] - lateral["base"]) * (stiffness - 1.0) > 0, lateral   # the right way
    assert abs(lateral["value"] / true["LATERAL_STIFFNESS"] - 1.0) <= 0.15, lateral
    assert lateral["ci95"][0] <= lateral["value"] <= lateral["ci95"][1]
    assert read_tir(out)["LATERAL_STIFFNESS"] == lateral["value"]

    longitudinal = rows["LONGITUDINAL_STIFFNESS"]
    if longitudinal["status"] == "fitted":
        moved, room = (longitudinal["value"] - longitudinal["base"],
                       true["LONGITUDINAL_STIFFNESS"] - longitudinal["base"])
        assert 0.0 < moved / room <= 1.0, longitudinal
    else:
        assert longitudinal["status"] in ("not excited", "not identified"), longitudinal
        assert read_tir(out)["LONGITUDINAL_STIFFNESS"] == base["LONGITUDINAL_STIFFNESS"]

    held = summary["held_out"]
    assert held["refit MF"]["Fy"]["rmse"] <= 0.6 * held["base MF"]["Fy"]["rmse"], held
    assert held["refit MF"]["Fx"]["rmse"] <= 1.01 * held["base MF"]["Fx"]["rmse"], held
    train_rmse = summary["rmse_train"]   # the transient rows are in "all rows" only
    assert train_rmse["refit (all rows)"]["Fy"] < train_rmse["base (all rows)"]["Fy"], train_rmse
