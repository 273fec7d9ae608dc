"""Issue 15, "in the node and the loop": a .tir written by `tyre fit` from small simulator bags (the
plant's tyre differs from the node's by known scaling factors) is what a real node process serves
once `pacejka.tir_file` points at it at run time over loopback DDS, and `tyre train --profile` with
that file trains a fusion bound to it, which `tyre fit --checkpoint` puts on top of the refit.

The node's served Magic Formula is checked against the fitted file's offline evaluation
(`physics.mf.MagicFormula.evaluate_point` on the file read back): exactly, for the same states. The
checkpoint's binding is checked where the node enforces it: the node refuses it on the base tyre and
accepts it, in one atomic change, with the fitted tyre.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

import numpy as np
import pytest

pytest.importorskip("sensor_msgs.msg")

from tyre_node.cli.main import main
from tyre_node.fusion.simbags import SimBagSpec, write_sim_bags
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.resources import default_tir_path
from tyre_node.sim.plant import PlantConfig

pytestmark = pytest.mark.timeout(300)

TRUE = {"LMUX": 0.93, "LKX": 1.12, "LMUY": 1.07, "LKY": 0.90}   # the plant's mismatch (scaling)
TRAIN = [SimBagSpec("random", 12.0, 1, "dry"), SimBagSpec("braking", None, 3, "dry"),
         SimBagSpec("step_steer", None, 7, "dry")]
HELD_OUT = [SimBagSpec("sine_with_dwell", None, 101, "wet")]
WHEEL = "fl"
BASE = default_tir_path()


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    """Bags, the fitted .tir, a profile naming it, and a fusion trained with that profile."""
    root = tmp_path_factory.mktemp("fitloop")
    plant = PlantConfig(scaling=TRUE)
    train = write_sim_bags(root / "train", TRAIN, internal_rate=500.0, plant=plant)
    val = write_sim_bags(root / "val", HELD_OUT, internal_rate=500.0, plant=plant)
    models = root / "models"
    fitted = models / "fitted.tir"
    t0 = time.monotonic()
    assert main(["fit", *map(str, train), "--tir", str(BASE), "-o", str(fitted), "--max-samples", "4000",
                 "--passes", "1", "--no-report", "--quiet"]) == 0
    fit_s = time.monotonic() - t0
    profile = models / "on_refit.yaml"   # relative names resolve against the profile's folder
    profile.write_text('/**:\n  ros__parameters:\n    pacejka.tir_file: "fitted.tir"\n'
                       "    pacejka.transient: true\n", encoding="utf-8")
    checkpoint = models / "on_refit.safetensors"
    assert main(["train", *map(str, train), "--profile", str(profile), "-o", str(checkpoint), "--epochs", "4",
                 "--members", "2", "--refit", "none", "--no-report", "--quiet"]) == 0  # the tyre is the refit
    return {"root": root, "train": train, "val": val, "fitted": fitted, "profile": profile,
            "checkpoint": checkpoint, "fit_s": fit_s}


def test_the_fit_moved_the_excited_factors_towards_the_plant(loop):
    summary = json.loads(loop["fitted"].with_suffix(".json").read_text())
    rows = {p["name"]: p for p in summary["parameters"]}
    for name in ("LMUY", "LKY", "LKX"):   # excited by these three short bags
        p = rows[name]
        assert p["status"] == "fitted", p
        assert abs(p["value"] / TRUE[name] - 1.0) < 0.03, p
    assert loop["fit_s"] < 120.0


# ------------------------------------------------------------------------------------------ 1: the node
def _points(n: int = 12) -> list[dict[str, float]]:
    rng = np.random.default_rng(5)
    return [{"slip_ratio": float(rng.uniform(-0.2, 0.2)), "slip_angle": float(rng.uniform(-0.12, 0.12)),
             "vertical_load": float(rng.uniform(2500.0, 6000.0)),
             "longitudinal_speed": float(rng.uniform(10.0, 30.0))} for _ in range(n)]


def _offline_mf(tir: Path, points: list[dict[str, float]]) -> list[tuple[float, ...]]:
    """The file's Magic Formula at each state (use mode 111, the file's pressure), as ISO-W wrench."""
    tp = read_tir(tir)
    mf = MagicFormula(tp, use_mode=111)
    out = []
    for ch in points:
        r = mf.evaluate_point(ch["vertical_load"], ch["slip_ratio"], ch["slip_angle"], 0.0, 0.0,
                              ch["longitudinal_speed"], tp["INFLPRES"])
        out.append((r.Fx, r.Fy, r.Fz, r.Mx, r.My, r.Mz))
    return out


def _served(client, proc, points, first_stamp_s: int) -> list[tuple[float, ...]]:
    """Publish each state 1 s apart in stamp (each one restarts the slip state: steady), wait for every
    pacejka output and return them in publishing order."""
    start = client.count(WHEEL, "pacejka")
    stamps = [(first_stamp_s + k) * 10**9 for k in range(len(points))]
    for stamp, ch in zip(stamps, points, strict=True):
        client.publish_state(WHEEL, ch, stamp)
    client.wait_until(lambda: client.count(WHEEL, "pacejka") >= start + len(points), 30, proc,
                      f"{len(points)} pacejka outputs")
    got = client.snapshot()[(WHEEL, "pacejka")][start:]
    assert [r.stamp_ns for r in got] == stamps
    return [r.values for r in got]


def _assert_equal(served, expected, what: str) -> None:
    for k, (a, b) in enumerate(zip(served, expected, strict=True)):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert math.isclose(x, y, rel_tol=1e-12, abs_tol=1e-9), (what, k, i, x, y)


@pytest.mark.timeout(180)
def test_the_node_switches_to_the_fitted_file_at_run_time_and_serves_it(loop):
    from testing.harness import ForceClient, NodeProcess
    fitted, checkpoint = loop["fitted"], loop["checkpoint"]
    points = _points()
    base_mf, refit_mf = _offline_mf(BASE, points), _offline_mf(fitted, points)
    # the fitted file really is another tyre on these states (Fx and Fy move by several per cent)
    assert max(abs(a[1] - b[1]) / max(abs(b[1]), 1.0) for a, b in zip(refit_mf, base_mf, strict=True)) > 0.03
    # the default profile: base tyre, learned fusion with the shipped (base-tyre) checkpoint
    with NodeProcess(["-p", f"wheels:=[{WHEEL}]", "-p", f"model_dirs:={fitted.parent}",
                      "-p", "diagnostics.period:=0.3", "-p", "record.enabled:=false"]) as proc:
        client = ForceClient((WHEEL,))
        try:
            client.wait_for_node(proc=proc)
            _assert_equal(_served(client, proc, points, 1), base_mf, "base")

            # the shipped checkpoint is bound to the base tyre: the fitted file alone is refused ...
            results = client.set_parameters({"pacejka.tir_file": str(fitted)})
            assert not results[0].successful and "trained for another tyre" in results[0].reason
            # ... and the fusion trained on the refit is refused on the base tyre
            results = client.set_parameters({"fusion.checkpoint": str(checkpoint)})
            assert not results[0].successful and "trained for another tyre" in results[0].reason
            _assert_equal(_served(client, proc, points, 100), base_mf, "base after the refusals")

            # both together, in one atomic change: the fitted tyre with the fusion trained on it
            results = client.set_parameters({"pacejka.tir_file": str(fitted), "fusion.checkpoint": str(checkpoint)})
            assert results[0].successful, results[0].reason
            assert client.get_parameters(["pacejka.tir_file", "fusion.checkpoint"]) == {
                "pacejka.tir_file": str(fitted), "fusion.checkpoint": str(checkpoint)}
            node_key = "/tyre_node: node"
            client.wait_for_diagnostics(
                lambda d: d.get(node_key, {}).get("tir_sha256") == _sha(fitted)[:12]
                and d[node_key].get("checkpoint_sha256") == _sha(checkpoint)[:12]
                and d[node_key].get("fusion_method") == "learned", 10, proc, "/diagnostics naming the fitted tyre")
            served = _served(client, proc, points, 200)
            _assert_equal(served, refit_mf, "refit")
            assert all(abs(s[1] - b[1]) > 1.0 for s, b in zip(served, base_mf, strict=True))
            fused = client.snapshot()[(WHEEL, "fused")][-len(points):]
            assert all(all(math.isfinite(v) for v in r.values) for r in fused)
        finally:
            client.close()
        assert proc.alive()


# ------------------------------------------------------------------------------------------ 2: the fusion on the refit
def test_the_fusion_trained_with_the_refit_profile_is_bound_to_the_fitted_tyre(loop):
    from tyre_node.core.profiles import node_physics
    from tyre_node.fusion.inference import load_fusion
    info = json.loads(loop["checkpoint"].with_suffix(".json").read_text())
    assert info["tyre"]["sha256"] == _sha(loop["fitted"]) != _sha(BASE)
    assert info["tyre"]["name"] == "fitted.tir"
    model = node_physics(loop["profile"])[0]   # the wheel model a node with that profile builds
    fusion = load_fusion(loop["checkpoint"], model)   # loadable: the node's own loader, every check it makes
    assert fusion.members == 2


def test_tyre_fit_checkpoint_puts_the_refit_fusion_on_top_of_the_refit(loop, capsys):
    """The same fit again (same bags, seed and settings: the same values) with --checkpoint: the
    held-out table's third row is the fusion trained on the refit, on top of it."""
    out = loop["root"] / "again" / "fitted.tir"
    code = main(["fit", *map(str, loop["train"]), "--val", *map(str, loop["val"]), "--tir", str(BASE),
                 "-o", str(out), "--max-samples", "4000", "--passes", "1", "--quiet",
                 "--checkpoint", str(loop["checkpoint"])])
    captured = capsys.readouterr()
    text = captured.out
    assert code == 0, captured.err
    assert "warning" not in captured.err
    summary = json.loads(out.with_suffix(".json").read_text())
    first = json.loads(loop["fitted"].with_suffix(".json").read_text())
    assert {p["name"]: p["value"] for p in summary["parameters"]} == \
        {p["name"]: p["value"] for p in first["parameters"]}
    held = summary["held_out"]
    assert set(held) == {"base MF", "refit MF", "refit MF + fusion"}
    from tyre_node.fusion.checkpoint import load_checkpoint

    # a channel whose correction the trainer shrank away (tau 0: it did not pay on its validation split)
    # is the refit MF's exactly; any other is corrected
    tau = dict(zip(("Fx", "Fy", "Mz"), load_checkpoint(loop["checkpoint"]).shrinkage, strict=True))
    for ch in ("Fx", "Fy"):
        assert held["refit MF"][ch]["rmse"] < held["base MF"][ch]["rmse"], (ch, held)
        assert math.isfinite(held["refit MF + fusion"][ch]["rmse"])
        assert (held["refit MF + fusion"][ch]["rmse"] == held["refit MF"][ch]["rmse"]) == (tau[ch] == 0.0), (ch, tau)
    assert "held-out refit MF + fusion" in text
    report = out.with_name("fitted_report.md").read_text()
    fused = held["refit MF + fusion"]["Fy"]["rmse"]
    assert f"| refit MF + fusion | Fy | {fused:.2f} N |" in report


def test_tyre_fit_warns_about_a_checkpoint_trained_on_the_base_tyre(loop, capsys):
    shipped = BASE.parents[1] / "fusion" / "default.safetensors"   # trained for the default tyre
    out = loop["root"] / "shipped" / "fitted.tir"
    code = main(["fit", *map(str, loop["train"]), "--val", *map(str, loop["val"]), "--tir", str(BASE),
                 "-o", str(out), "--max-samples", "4000", "--passes", "1", "--no-report", "--quiet",
                 "--checkpoint", str(shipped)])
    err = capsys.readouterr().err
    assert code == 0
    assert "warning: --checkpoint default.safetensors was trained on the base tyre" in err
    assert "refit MF + fusion" in json.loads(out.with_suffix(".json").read_text())["held_out"]
