"""Issue 16 item 7: references that lack a channel.

A simulator that models no aligning moment publishes a reference Mz of exactly 0 (or NaN). Real MCAP
bags from the embedded simulator with such a reference train (the real trainer and the `tyre train`
CLI), the channel is detected before the fit and named, it is left out of the loss and the metrics,
the checkpoint marks it, and the fused Mz is the Magic Formula's, offline and in a real node process
over loopback DDS. A checkpoint the loader would refuse is never written."""
from __future__ import annotations

import json
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

from pathlib import Path

import numpy as np
import pytest
import torch

from tyre_node.fusion.channels import check_names, measured_mask, plan_channels
from tyre_node.fusion.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tyre_node.fusion.features import build_features, force_scale
from tyre_node.fusion.inference import LearnedFusion, load_fusion
from tyre_node.fusion.train import Arrays, TrainConfig, fit

from _fusion_helpers import CONSTANTS, random_model_outputs, random_operating_points, random_relaxed, random_tensors

torch.set_num_threads(1)
HIDDEN = (16, 16)


# ----------------------------------------------------------------------------------- the channel plan
def test_plan_names_nan_zero_and_declared_channels():
    ref = np.column_stack([np.linspace(-1, 1, 50), np.full(50, np.nan), np.zeros(50)])
    plan = plan_channels(ref)
    assert plan.unmeasured == ("Fy", "Mz")
    assert "NaN" in plan.reasons["Fy"] and "zero" in plan.reasons["Mz"]
    assert "Mz is unmeasured" in plan.messages()[1] and "Magic Formula" in plan.messages()[1]
    # a channel NaN in some samples only stays measured; those samples are masked
    ref[:10, 1], ref[::2, 2] = 5.0, np.nan
    ref[1::2, 2] = 3.0
    plan = plan_channels(ref, declared=["Fx"])
    assert plan.unmeasured == ("Fx",) and plan.reasons["Fx"] == "declared unmeasured"
    mask = measured_mask(ref, plan.unmeasured)
    assert not mask[:, 0].any() and mask[:10, 1].all() and not mask[10:, 1].any()
    assert mask[1::2, 2].all() and not mask[::2, 2].any()
    with pytest.raises(ValueError, match="nothing to learn"):
        plan_channels(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="always the Magic Formula's"):
        check_names(["Fz"])


# ------------------------------------------------------------------------ checkpoint and fallback
def test_checkpoint_marks_the_channel_and_the_fused_force_falls_back_to_the_mf(tmp_path):
    saved = save_checkpoint(tmp_path / "no_mz.safetensors", random_tensors(1, HIDDEN), HIDDEN, {},
                            unmeasured=("Mz",))
    loaded = load_checkpoint(tmp_path / "no_mz.safetensors")
    assert saved.unmeasured == loaded.unmeasured == ("Mz",)
    assert json.loads((tmp_path / "no_mz.json").read_text())["unmeasured"] == ["Mz"]
    rng = np.random.default_rng(2)
    op = random_operating_points(rng, 400)
    pac, bru = random_model_outputs(rng, op)
    rel = random_relaxed(rng, op)
    fusion = LearnedFusion(loaded)
    fused = fusion.fuse_batch(op, pac, bru, rel)
    np.testing.assert_array_equal(fused[:, 2], pac[:, 2])          # exactly the MF's Mz, unclamped
    assert np.max(np.abs(fused[:, :2] - pac[:, :2])) > 1.0          # Fx, Fy still corrected
    full = LearnedFusion(load_checkpoint(save_checkpoint(tmp_path / "all.safetensors", random_tensors(1, HIDDEN),
                                                         HIDDEN, {}).path))
    assert np.max(np.abs(full.fuse_batch(op, pac, bru, rel)[:, 2] - pac[:, 2])) > 0.1
    # the node's one-sample path (folded network) agrees, Mz bit for bit
    from types import SimpleNamespace
    for i in range(0, 400, 37):
        inp = SimpleNamespace(**{k: float(v[i]) for k, v in op.items()})
        one = fusion.fuse(inp, pac[i], bru[i], rel[i, 0], rel[i, 1])
        assert one[2] == pac[i, 2]
        np.testing.assert_allclose(one[:2], fused[i, :2], rtol=1e-12, atol=1e-9)


def test_a_checkpoint_the_loader_refuses_is_never_written(tmp_path):
    tensors = random_tensors(3, HIDDEN)
    tensors["guard.bounds"] = np.array([1.3, 0.0])   # what a zero Mz reference used to produce
    with pytest.raises(CheckpointError, match="must be > 0"):
        save_checkpoint(tmp_path / "bad.safetensors", tensors, HIDDEN, {})
    with pytest.raises(CheckpointError, match="unmeasured"):
        save_checkpoint(tmp_path / "bad.safetensors", random_tensors(3, HIDDEN), HIDDEN, {},
                        unmeasured=("Fx", "Fy", "Mz"))
    with pytest.raises(CheckpointError, match="non-finite"):
        save_checkpoint(tmp_path / "bad.safetensors", random_tensors(3, HIDDEN), HIDDEN, {"x": float("nan")})
    assert list(tmp_path.iterdir()) == []   # neither file, nor a temporary


def test_fit_ignores_an_unmeasured_channel_and_its_nan_samples():
    """A known mismatch in Fx and Fy is learned with Mz NaN everywhere and Fy NaN in a third of the
    samples; the loss never sees a NaN and the guard bounds stay finite and positive."""
    def arrays(seed: int, n: int) -> Arrays:
        rng = np.random.default_rng(seed)
        op = random_operating_points(rng, n)
        pac, bru = random_model_outputs(rng, op)
        ref = pac * [1.08, 0.94, 1.0] + rng.normal(0, 5.0, pac.shape)
        ref[:, 2] = np.nan
        ref[rng.random(n) < 0.33, 1] = np.nan
        return Arrays(build_features(op, pac, bru, random_relaxed(rng, op), CONSTANTS), pac,
                      force_scale(op["Fz"], op["road_friction"]), ref)

    train, val = arrays(5, 6000), arrays(6, 1500)
    res = fit(train, val, CONSTANTS, TrainConfig(seed=0, max_epochs=25, patience=5, batch_size=256,
                                                 progress=False, hidden=(32, 32), unmeasured=("Mz",)))
    assert all(np.isfinite(h["val_loss"]) for h in res.history)
    assert np.all(res.tensors["guard.bounds"] > 0)
    from tyre_node.fusion.checkpoint import Checkpoint
    fusion = LearnedFusion(Checkpoint(None, {k: np.asarray(v, float) for k, v in res.tensors.items()},
                                      res.hidden, "", unmeasured=("Mz",)))
    rng = np.random.default_rng(6)
    op = random_operating_points(rng, 1500)
    pac, bru = random_model_outputs(rng, op)
    fused = fusion.fuse_batch(op, pac, bru, random_relaxed(rng, op))
    ok = ~np.isnan(val.reference)
    def rmse(pred: np.ndarray, ch: int) -> float:
        return float(np.sqrt(np.mean((pred[ok[:, ch], ch] - val.reference[ok[:, ch], ch]) ** 2)))

    for ch in (0, 1):
        assert rmse(fused, ch) < 0.5 * rmse(pac, ch), ch
    np.testing.assert_array_equal(fused[:, 2], pac[:, 2])


# --------------------------------------------------------------------- real bags, trainer, node
@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    pytest.importorskip("sensor_msgs.msg")
    from tyre_node.fusion.simbags import write_sim_bag

    root = tmp_path_factory.mktemp("unmeasured")
    out = {}
    for fill in ("zero", "nan"):
        value = 0.0 if fill == "zero" else float("nan")
        kw = dict(internal_rate=500.0, unmodelled={"Mz": value})
        out[fill] = ([write_sim_bag(root / fill / "train", "braking", 3.0, seed=1, road="dry", **kw),
                      write_sim_bag(root / fill / "train", "step_steer", 3.0, seed=2, road="snow", **kw)],
                     [write_sim_bag(root / fill / "eval", "slalom", 3.0, seed=3, road="dry", **kw)])
    return root, out


@pytest.fixture(scope="module")
def trained_zero_mz(bags):
    """The Mz == 0 bags through the real trainer (run_training)."""
    from tyre_node.cli.train import node_physics
    from tyre_node.fusion.train import TrainJob, run_training

    root, out = bags
    train, held_out = out["zero"]
    model, rules, tyre, profile = node_physics(None)
    job = TrainJob(train, root / "out" / "zero_mz.safetensors", model, tyre, rules, held_out,
                   TrainConfig(seed=0, max_epochs=6, patience=6, hidden=HIDDEN, progress=False), profile=profile)
    return run_training(job)


@pytest.mark.timeout(120)
def test_zero_mz_bags_train_and_report(trained_zero_mz, capfd):
    outcome = trained_zero_mz
    assert outcome.channels.unmeasured == ("Mz",) and "zero" in outcome.channels.reasons["Mz"]
    from tyre_node.cli.train import node_physics

    model, _, _, _ = node_physics(None)
    ckpt = load_fusion(outcome.checkpoint, model)
    assert ckpt.unmeasured == ("Mz",) and "LTR" not in ckpt.refit  # the Mz stage was not refitted
    assert ckpt.info["reference_channels"]["unmeasured"] == ["Mz"]
    for model in ("pacejka", "brush", "fused"):
        assert outcome.metrics[model]["Mz"]["rmse"] is None and outcome.metrics[model]["Mz"]["samples"] == 0
        assert outcome.metrics[model]["Fx"]["rmse"] > 0
    held = outcome.held_out
    served = ckpt.fuse_batch(held.op, held.pacejka, held.brush, held.relaxed)
    np.testing.assert_array_equal(served[:, 2], held.pacejka[:, 5])
    report = outcome.report.read_text()
    assert "Unmeasured reference channels:** Mz" in report and "| fused | Mz | unmeasured |" in report


@pytest.mark.timeout(120)
def test_nan_mz_bags_train_through_the_cli(bags, tmp_path, capsys):
    from tyre_node.cli.main import main

    root, out = bags
    train, held_out = out["nan"]
    target = tmp_path / "nan_mz.safetensors"
    rc = main(["train", *map(str, train), "--val", *map(str, held_out), "-o", str(target), "--epochs", "4",
               "--hidden", "16,16", "--quiet", "--no-report"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "reference channel Mz is unmeasured (no finite value: NaN in every sample)" in captured.err
    assert "unmeas." in captured.out
    assert load_checkpoint(target).unmeasured == ("Mz",)
    # declaring a channel by option: Fy too
    rc = main(["train", *map(str, train), "-o", str(tmp_path / "no_fy.safetensors"), "--epochs", "2",
               "--hidden", "16,16", "--quiet", "--no-report", "--unmeasured", "Fy"])
    assert rc == 0 and load_checkpoint(tmp_path / "no_fy.safetensors").unmeasured == ("Fy", "Mz")
    with pytest.raises(SystemExit):
        main(["train", *map(str, train), "-o", str(tmp_path / "x.safetensors"), "--unmeasured", "Fz"])
    assert "invalid choice: 'Fz'" in capsys.readouterr().err


@pytest.mark.timeout(120)
def test_the_node_serves_the_mf_mz_for_an_unmeasured_channel(trained_zero_mz):
    """A real node process over loopback DDS with the zero-Mz checkpoint: fused Mz == pacejka Mz exactly,
    fused Fx and Fy corrected."""
    from tyre_node.resources import package_share

    from testing.harness import ForceClient, NodeProcess

    tir = package_share() / "config" / "tyres" / "PacejkaBook_Defaults.tir"
    wheels, n = ("fl",), 40
    with NodeProcess(["-p", "wheels:=[fl]", "-p", f"pacejka.tir_file:={tir}", "-p", "fusion.method:=learned",
                      "-p", f"fusion.checkpoint:={trained_zero_mz.checkpoint}", "-p", "qos.depth:=1000",
                      "-p", f"model_dirs:={Path(trained_zero_mz.checkpoint).parent}"]) as proc:
        client = ForceClient(wheels)
        try:
            client.wait_for_node(proc=proc)
            rng = np.random.default_rng(7)
            base = 1_700_000_000_000_000_000
            for k in range(n):
                state = {"slip_ratio": float(rng.uniform(-0.2, 0.2)), "slip_angle": float(rng.uniform(-0.15, 0.15)),
                         "vertical_load": float(rng.uniform(2000.0, 6000.0))}
                if k % 2 == 0:  # the others: unknown friction, the MF for every channel (issue 16 item 3)
                    state["road_friction"] = float(rng.uniform(0.4, 1.0))
                client.publish_state("fl", state, base + k * 1_000_000)
            client.wait_until(lambda: all(client.count("fl", m) >= n for m in ("pacejka", "fused")), 30, proc,
                              "all outputs")
            got = client.snapshot()
        finally:
            client.close()
    pacejka = {r.stamp_ns: r.values for r in got[("fl", "pacejka")]}
    fused = {r.stamp_ns: r.values for r in got[("fl", "fused")]}
    assert set(fused) == set(pacejka) and len(fused) == n
    with_mu = sorted(fused)[0::2]
    assert all(fused[s][5] == pacejka[s][5] for s in fused)                    # Mz: the MF's, exactly
    assert max(abs(fused[s][0] - pacejka[s][0]) for s in with_mu) > 1.0        # Fx: corrected
    assert all(fused[s] == pacejka[s] for s in sorted(fused)[1::2])            # no road_friction: the MF
