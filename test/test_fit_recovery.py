"""Issue 15 acceptance on simulator bags (real MCAP, the real `tyre fit` command line): the plant's
tyre differs from the node's by known scaling factors (`PlantConfig.scaling`, with the plant's
relaxation and sensor noise on). The `scaling` preset must recover every excited factor within 2 %
and inside its reported 95 % CI, report the factors the bags do not excite as not fitted, halve the
held-out RMSE of Fx and Fy against the base MF, and write a .tir whose evaluation through the node's
evaluator gives exactly the RMSE it reports."""
import json

import numpy as np
import pytest

pytest.importorskip("sensor_msgs.msg")

from tyre_node.cli.main import main
from tyre_node.cli.train import node_physics
from tyre_node.fit.data import node_forces
from tyre_node.fusion.dataset import load_bags
from tyre_node.fusion.features import fxfymz
from tyre_node.fusion.simbags import write_sim_bag
from tyre_node.physics.tir import read_tir
from tyre_node.sim.plant import PlantConfig

pytestmark = pytest.mark.timeout(300)

# a mismatch unlike the simulator's default one: less grip in x, more in y, softer Fx, stiffer Fy
TRUE = {"LMUX": 0.92, "LMUY": 1.06, "LKX": 0.90, "LKY": 1.10, "LTR": 0.88}
TRAIN = [("random", 30.0, 1, "dry"), ("braking", None, 3, "dry"), ("acceleration", None, 5, "dry"),
         ("step_steer", None, 7, "dry"), ("slalom", None, 9, "snow")]
HELD_OUT = [("sine_with_dwell", None, 101, "wet"), ("braking", None, 103, "wet")]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    root = tmp_path_factory.mktemp("fit")
    plant = PlantConfig(scaling=TRUE)
    train = [write_sim_bag(root / "train", m, d, s, r, internal_rate=500.0, plant=plant) for m, d, s, r in TRAIN]
    val = [write_sim_bag(root / "val", m, d, s, r, internal_rate=500.0, plant=plant) for m, d, s, r in HELD_OUT]
    out = root / "out" / "fitted.tir"
    code = main(["fit", *map(str, train), "--val", *map(str, val), "-o", str(out), "--max-samples", "30000",
                 "--quiet"])
    assert code == 0
    return out, json.loads(out.with_suffix(".json").read_text()), train, val


def test_every_excited_factor_is_recovered_within_2_percent_and_its_ci(fitted):
    _, summary, _, _ = fitted
    rows = {p["name"]: p for p in summary["parameters"]}
    for name, true in TRUE.items():
        p = rows[name]
        assert p["status"] == "fitted", p
        assert abs(p["value"] / true - 1.0) <= 0.02, p
        assert p["ci95"][0] <= true <= p["ci95"][1], p
    # the base file's shifts are zero: their scalings change nothing, so they must not be "fitted"
    for name in ("LHX", "LVX", "LHY", "LVY", "LVYKA"):
        assert name in summary["without_effect"] or rows[name]["status"] == "not excited", name
    for p in rows.values():  # whatever else was fitted is a real 1.0 of the plant: its CI holds 1
        if p["name"] not in TRUE and p["status"] == "fitted":
            assert p["ci95"][0] <= 1.0 <= p["ci95"][1], p


def test_held_out_rmse_is_at_most_half_the_base_mf(fitted):
    _, summary, _, _ = fitted
    held = summary["held_out"]
    for ch in ("Fx", "Fy"):
        assert held["refit MF"][ch]["rmse"] <= 0.5 * held["base MF"][ch]["rmse"], (ch, held)


def test_the_written_tir_gives_exactly_the_reported_forces(fitted):
    out, summary, train, _ = fitted
    model, rules, base, _ = node_physics(None)
    samples, _, _ = load_bags(train, model, rules)
    written = read_tir(out)
    steady = summary["rows"]["fitted"]
    pred = node_forces(model, written, samples)
    err = pred - fxfymz(samples.reference)
    rmse_all = {ch: float(np.sqrt(np.mean(err[:, i] ** 2))) for i, ch in enumerate(("Fx", "Fy", "Mz"))}
    assert rmse_all == summary["rmse_train"]["refit (all rows)"]
    assert steady < len(samples)
    fitted_values = {p["name"]: p["value"] for p in summary["parameters"] if p["status"] == "fitted"}
    for name, value in fitted_values.items():
        assert written[name] == value
    text = out.read_text()
    assert text.startswith("$ fitted by tyre fit (tyre_node ")
    assert all(h["sha256"] in text for h in summary["bags"])
    assert "training RMSE (fitted rows) before -> after" in text
    report = out.with_name("fitted_report.md").read_text()
    assert "| LMUX | pure Fx |" in report and "## What would identify the rest" in report
    for png in ("slip", "residuals", "ellipse"):
        assert out.with_name(f"fitted_{png}.png").stat().st_size > 10_000
