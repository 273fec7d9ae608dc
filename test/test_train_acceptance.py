"""Issue 6 acceptance: trained on simulator bags of the training manoeuvres (dry, snow, ice roads),
evaluated on bags of manoeuvres and a friction level absent from training (sine with dwell and
mu-split braking, and braking on a wet road, mu 0.7): fused RMSE <= 0.5 x the best single model's
(pacejka, brush) for Fx and for Fy, and below both blends. Real MCAP bags, the real trainer, the
served (numpy) checkpoint. The bags use the simulator's default 1 kHz integration, as the shipped checkpoint does."""
import json

import pytest

pytest.importorskip("sensor_msgs.msg")

from tyre_node.core.profiles import node_physics
from tyre_node.fusion.checkpoint import load_checkpoint
from tyre_node.fusion.report import acceptance_ratios
from tyre_node.fusion.simbags import DEFAULT_EVALUATION, DEFAULT_TRAINING, write_sim_bags
from tyre_node.fusion.train import TrainConfig, TrainJob, run_training

# the 4-member ensemble trains in one batched pass, about 2-3x one network's time (it took 274 s of
# training on the loaded 2-core machine of 2026-12-17; simulating the 18 bags comes on top)
pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def outcome(tmp_path_factory):
    root = tmp_path_factory.mktemp("acceptance")
    train = write_sim_bags(root / "train", list(DEFAULT_TRAINING))
    held_out = write_sim_bags(root / "eval", list(DEFAULT_EVALUATION))
    model, rules, tyre, profile = node_physics(None)
    job = TrainJob(train, root / "out" / "accept.safetensors", model, tyre, rules, held_out,
                   TrainConfig(seed=0, progress=False), profile=profile)
    return run_training(job)


def test_held_out_data_is_really_held_out(outcome):
    train_roads = {s.road for s in DEFAULT_TRAINING}
    train_manoeuvres = {s.maneuver for s in DEFAULT_TRAINING}
    assert "wet" not in train_roads
    assert {"sine_with_dwell", "mu_split_braking"}.isdisjoint(train_manoeuvres)
    assert len(outcome.held_out) > 5000


def test_fused_halves_the_best_single_model_and_beats_both_blends(outcome):
    ratios = acceptance_ratios(outcome.metrics)
    for ch in ("Fx", "Fy"):
        assert ratios[ch]["vs_best_single"] <= 0.5, (ch, ratios, outcome.metrics)
        assert ratios[ch]["vs_linear"] < 1.0 and ratios[ch]["vs_sigmoid"] < 1.0, (ch, ratios)


def test_checkpoint_report_and_metadata_written(outcome):
    ck = outcome.checkpoint
    info = json.loads(ck.with_suffix(".json").read_text())
    assert info["metrics"]["models"]["fused"]["Fy"]["rmse"] == outcome.metrics["fused"]["Fy"]["rmse"]
    assert len(info["training"]["bags"]) == len(DEFAULT_TRAINING)
    assert all(len(b["sha256"]) == 64 for b in info["training"]["bags"])
    assert info["versions"]["torch"]
    assert load_checkpoint(ck).sha256 == info["weights_sha256"]
    report = outcome.report.read_text()
    assert "| fused | Fx |" in report and "only |actual| > 5 % of peak" in report
    for png in ("transient", "errors", "scatter", "training"):
        assert (ck.parent / f"{ck.stem}_{png}.png").stat().st_size > 10_000
