"""Issue 15 acceptance, different tyre: the simulator's plant runs another .tir (the default tyre with
other primary coefficients: friction, stiffness, shape, curvature, load dependence, trail), the node
the default one. The `pure` preset must bring the held-out RMSE of Fx and Fy to <= 0.5x the base
MF's, and the written file must build as the node's physics (what `pacejka.tir_file` switches to)."""
import json
from pathlib import Path

import pytest

pytest.importorskip("sensor_msgs.msg")

from tyre_node.cli.main import main
from tyre_node.cli.train import node_physics
from tyre_node.fit.tirwrite import render
from tyre_node.fusion.simbags import write_sim_bag
from tyre_node.physics.tir import read_tir
from tyre_node.sim.plant import PlantConfig

pytestmark = pytest.mark.timeout(1200)  # about 50 s of CPU; the wall time is the shared machine's
BASE = Path(__file__).resolve().parents[1] / "config" / "tyres" / "PacejkaBook_Defaults.tir"
OTHER = {"PCX1": 1.5, "PDX1": 1.1, "PDX2": -0.08, "PEX1": -0.5, "PKX1": 19.0, "PCY1": 1.4, "PDY1": 0.9,
         "PDY2": -0.08, "PEY1": -0.8, "PKY1": -18.0, "PKY2": 1.7, "QBZ1": 9.0, "QDZ1": 0.10}
TRAIN = [("random", 30.0, 1, "dry"), ("braking", None, 3, "dry"), ("acceleration", None, 5, "dry"),
         ("step_steer", None, 7, "dry"), ("slalom", None, 9, "snow")]
HELD_OUT = [("sine_with_dwell", None, 101, "wet"), ("braking", None, 103, "wet")]


def test_pure_preset_halves_the_held_out_error_on_a_different_tyre(tmp_path):
    other = tmp_path / "other.tir"
    other.write_bytes(render(BASE.read_bytes(), OTHER, read_tir(BASE), ["another tyre (test_fit_tyre)"]))
    plant = PlantConfig(tir_path=str(other), scaling={})
    train = [write_sim_bag(tmp_path / "train", m, d, s, r, internal_rate=500.0, plant=plant) for m, d, s, r in TRAIN]
    val = [write_sim_bag(tmp_path / "val", m, d, s, r, internal_rate=500.0, plant=plant) for m, d, s, r in HELD_OUT]
    out = tmp_path / "fitted" / "pure.tir"
    code = main(["fit", *map(str, train), "--val", *map(str, val), "--tir", str(BASE), "--params", "pure",
                 "-o", str(out), "--max-samples", "12000", "--no-report", "--quiet"])
    assert code == 0
    held = json.loads(out.with_suffix(".json").read_text())["held_out"]
    for ch in ("Fx", "Fy"):
        assert held["refit MF"][ch]["rmse"] <= 0.5 * held["base MF"][ch]["rmse"], (ch, held)
    model, _, tyre, _ = node_physics(None, tir=out)
    assert Path(tyre.path) == out.resolve() and model.mf.tp.sha256 == tyre.sha256
