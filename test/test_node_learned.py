"""fusion.method=learned in a real node process over loopback DDS: force/fused equals the inference
module's `LearnedFusion.fuse` for the same inputs exactly (Fx, Fy, Mz; Fz, Mx, My are the Magic
Formula's), force/fused_std its `predict_many` standard deviation with the same stamp, and both are
recorded; the checkpoint's sha256 is in /diagnostics, and a corrupted checkpoint or a tyre the
checkpoint was not trained for is refused at run time with the reason while serving goes on."""
from __future__ import annotations

import os
import shutil
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

import numpy as np
import pytest

from tyre_node.fusion.checkpoint import load_checkpoint
from tyre_node.fusion.inference import load_fusion
from tyre_node.physics import wheel
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.resources import package_share

WHEELS = ("fl", "rr")
MODELS = ("pacejka", "brush", "fused", "fused_std")
SHARE = package_share() / "config"
TIR = SHARE / "tyres" / "PacejkaBook_Defaults.tir"
MF61 = SHARE / "tyres" / "MagicFormula61_Paramerters.tir"
CHECKPOINT = SHARE / "fusion" / "default.safetensors"
N_STATES = 50
DT_NS = 1_000_000


MODEL_DIR: list = [None]


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    from testing.harness import ForceClient, NodeProcess
    MODEL_DIR[0] = tmp_path_factory.mktemp("models")  # model files may come from here (model_dirs)
    with NodeProcess(["-p", "wheels:=[fl, rr]", "-p", f"pacejka.tir_file:={TIR}", "-p", f"model_dirs:={MODEL_DIR[0]}",
                      "-p", "fusion.method:=learned", "-p", f"fusion.checkpoint:={CHECKPOINT}",
                      "-p", "qos.depth:=1000", "-p", "diagnostics.period:=0.2"]) as proc:
        client = ForceClient(WHEELS, outputs=MODELS)
        try:
            client.wait_for_node(proc=proc)
            yield proc, client
        finally:
            client.close()


def _states(rng: np.random.Generator, n: int) -> list[dict[str, float]]:
    states = []
    for _ in range(n):
        ch = {"slip_ratio": rng.uniform(-0.3, 0.3), "slip_angle": rng.uniform(-0.2, 0.2),
              "vertical_load": rng.uniform(1000.0, 7000.0)}
        if rng.random() < 0.5:
            ch["pressure"] = rng.uniform(1.8e5, 2.6e5)
        if rng.random() < 0.5:
            ch["road_friction"] = rng.uniform(0.5, 1.0)
        if rng.random() < 0.5:
            ch["longitudinal_speed"] = rng.uniform(5.0, 40.0)
        states.append({k: float(v) for k, v in ch.items()})
    return states


def _node_model() -> wheel.WheelModel:
    return wheel.WheelModel(MagicFormula(read_tir(TIR), use_mode=111), brush="derived",
                            pacejka_transient=False, max_gap_s=0.1, relaxation="nonlinear")  # the default profile's


def _expected(states, stamps, checkpoint=CHECKPOINT):
    """What the node must publish, from the physics layer and the inference module directly."""
    model = _node_model()
    fusion = load_fusion(checkpoint, model)
    state, out = wheel.WheelState(), []
    for ch, stamp in zip(states, stamps, strict=True):
        inp = wheel.WheelInput(
            Fz=ch["vertical_load"], kappa=ch["slip_ratio"], alpha=ch["slip_angle"], gamma=0.0,
            Vx=ch.get("longitudinal_speed", model.default_vx),
            P=ch.get("pressure", model.default_pressure), phit=0.0,
            road_friction=ch.get("road_friction", 1.0), omega=None)
        r = wheel.step(model, state, inp, stamp, fusion.fusion_model)  # its own slips, at its relaxation scale
        (fused,), (std,) = fusion.predict_many([(inp, r.pacejka, r.brush, *r.fusion_slips)])
        fx, fy, mz = fused
        p = r.pacejka
        # a state without road_friction gets the Magic Formula (issue 16 item 3: unknown friction), and
        # no fused_std: the ensemble's spread is not the MF's uncertainty
        known = "road_friction" in ch
        out.append({"pacejka": r.pacejka, "brush": r.brush,
                    "fused": (fx, fy, p[2], p[3], p[4], mz) if known else tuple(p),
                    "fused_std": tuple(std) if known else None})
    return out


def _publish_and_check(proc, client, seed: int, base_ns: int, checkpoint=CHECKPOINT) -> None:
    client.clear()
    rng = np.random.default_rng(seed)
    sent = {w: (_states(rng, N_STATES), [base_ns + i * 10**12 + k * DT_NS for k in range(N_STATES)])
            for i, w in enumerate(WHEELS)}
    for k in range(N_STATES):
        for w in WHEELS:
            client.publish_state(w, sent[w][0][k], sent[w][1][k])
    with_std = {w: sum("road_friction" in ch for ch in sent[w][0]) for w in WHEELS}
    client.wait_until(lambda: all(client.count(w, m) >= (with_std[w] if m == "fused_std" else N_STATES)
                                  for w in WHEELS for m in MODELS), 30, proc, "all outputs")
    got = client.snapshot()
    for w in WHEELS:
        everything = _expected(*sent[w], checkpoint)
        for m in MODELS:
            published = [k for k in range(N_STATES) if everything[k][m] is not None]
            expected = [everything[k] for k in published]
            assert [r.stamp_ns for r in got[(w, m)]] == [sent[w][1][k] for k in published]
            assert len(published) == (with_std[w] if m == "fused_std" else N_STATES)
            for k, r in enumerate(got[(w, m)]):
                if m in ("fused", "fused_std"):
                    # the node fuses all the states of a wake-up in one matrix product: each row is
                    # the same arithmetic, but BLAS may sum in another order than for one sample; the
                    # std divides that ~1e-13 relative difference of the members' forces by their
                    # spread (a few N of forces of thousands), hence its wider tolerance
                    np.testing.assert_allclose(r.values, expected[k][m], rtol=1e-13 if m == "fused" else 1e-9,
                                               atol=1e-9, err_msg=str((w, m, k)))
                else:
                    assert r.values == tuple(expected[k][m]), (w, m, k)  # exact
    fused = np.array([r.values for r in got[("fl", "fused")]])
    pacejka = np.array([r.values for r in got[("fl", "pacejka")]])
    assert np.any(np.abs(fused[:, [0, 1]] - pacejka[:, [0, 1]]) > 1.0)  # the net does something
    std = np.array([r.values for r in got[("fl", "fused_std")]])
    assert np.all(std > 0) and np.ptp(std[:, 0]) > 0.1   # a sigma for every component, varying with the input


def _assert_recorded(proc, output: str) -> None:
    """Every wheel's force/<output> is in the node's (still open) recording, with messages: the
    project's reader reads a file without a summary up to its last flushed record."""
    from tyre_node.bag.reader import BagReader

    topics = [f"/wheels/{w}/force/{output}" for w in WHEELS]
    deadline = time.monotonic() + 10
    while True:
        files = sorted(proc.record_dir.rglob("*.mcap"))
        counts = {name: t.count for name, t in BagReader(files).topics.items()} if files else {}
        if all(counts.get(t, 0) > 0 for t in topics) or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert all(counts.get(t, 0) > 0 for t in topics), counts


def _node_status(client) -> dict[str, str]:
    from testing.harness import diagnostics_values
    msg = client.latest_diagnostics(after_ns=time.time_ns(), timeout=5)
    return diagnostics_values(msg)["/tyre_node: node"]


@pytest.mark.timeout(90)
def test_learned_output_equals_the_inference_module(node):
    proc, client = node
    _publish_and_check(proc, client, 3, 1_700_000_000_000_000_000)
    status = _node_status(client)
    assert status["fusion_method"] == "learned"
    _assert_recorded(proc, "fused_std")
    assert status["checkpoint_sha256"] == load_checkpoint(CHECKPOINT).sha256[:12]


@pytest.mark.timeout(90)
def test_bad_checkpoints_are_refused_with_the_reason(node):
    proc, client = node
    tmp_path = MODEL_DIR[0]
    broken = tmp_path / "broken.safetensors"
    shutil.copy(CHECKPOINT, broken)
    shutil.copy(CHECKPOINT.with_suffix(".json"), tmp_path / "broken.json")
    blob = bytearray(broken.read_bytes())
    blob[-5] ^= 0x40
    broken.write_bytes(bytes(blob))
    res = client.set_parameters({"fusion.checkpoint": str(broken)})[0]
    assert not res.successful and "fusion.checkpoint" in res.reason and "sha256" in res.reason, res
    res = client.set_parameters({"fusion.checkpoint": str(tmp_path / "missing.safetensors")})[0]
    assert not res.successful and "missing.safetensors" in res.reason, res
    # the checkpoint names the tyre it was trained for: another tyre is refused while learned
    res = client.set_parameters({"pacejka.tir_file": str(MF61)})[0]
    assert not res.successful and "trained for" in res.reason, res
    # switching away and back works; serving continued with the same checkpoint throughout
    assert client.set_parameters({"fusion.method": "linear"})[0].successful
    assert client.set_parameters({"fusion.method": "learned"})[0].successful
    _publish_and_check(proc, client, 4, 1_750_000_000_000_000_000)
    assert proc.alive()


def _serve_variant(proc, client, name: str, seed: int, start_ns: int, relaxation_scale=None, refit_sigma=None):
    """Serve the shipped checkpoint with another `relaxation_scale` or `refit_sigma`, check every output against
    `_expected` (as above) and return (its expected outputs, the shipped checkpoint's) for the same states; the
    node is switched back to the shipped checkpoint afterwards."""
    from tyre_node.fusion.checkpoint import save_checkpoint

    shipped = load_checkpoint(CHECKPOINT)
    variant = MODEL_DIR[0] / f"{name}.safetensors"
    save_checkpoint(variant, shipped.tensors, shipped.hidden, {"tyre": shipped.info["tyre"]}, shipped.unmeasured,
                    shipped.refit, shipped.shrinkage, shipped.refit_kappa, shipped.relaxation,
                    relaxation_scale or shipped.relaxation_scale, refit_sigma)
    try:
        assert client.set_parameters({"fusion.checkpoint": str(variant)})[0].successful
        _publish_and_check(proc, client, seed, start_ns, variant)
        rng = np.random.default_rng(seed)
        states, stamps = _states(rng, N_STATES), [start_ns + k * DT_NS for k in range(N_STATES)]
        return _expected(states, stamps, variant), _expected(states, stamps)
    finally:
        assert client.set_parameters({"fusion.checkpoint": str(CHECKPOINT)})[0].successful


@pytest.mark.timeout(90)
def test_a_checkpoint_with_a_relaxation_scale_is_served_on_its_own_slip_state(node):
    """The fused force of a checkpoint whose `relaxation_scale` is not 1 comes from a second slip state the
    node carries at that scale (what `tyre train` replayed its features with), and force/pacejka and
    force/brush stay at the tyre's relaxation lengths: every output equals `_expected` exactly as above."""
    proc, client = node
    a, b = _serve_variant(proc, client, "scaled", 5, 1_800_000_000_000_000_000, relaxation_scale=(2.5, 0.8))
    assert load_fusion(MODEL_DIR[0] / "scaled.safetensors", _node_model()).fusion_model.relaxation_scale == (2.5, 0.8)
    # the scale matters for these states: the fused force differs from the shipped checkpoint's
    assert max(abs(x["fused"][0] - y["fused"][0]) for x, y in zip(a, b, strict=True)) > 1.0
    assert all(x["pacejka"] == y["pacejka"] and x["brush"] == y["brush"] for x, y in zip(a, b, strict=True))


@pytest.mark.timeout(90)
def test_a_checkpoint_with_unexcited_names_publishes_the_parameter_term_in_its_std(node):
    """A checkpoint whose `refit_sigma` names unexcited refit names (`uncertainty.py`, the parameter term)
    is served with that term in force/fused_std: every output equals `_expected` (the offline
    `predict_many`, itself held to the closed form in test_fusion_parameter_sigma), and the term is
    there: the published std differs from the shipped checkpoint's by more than 1 N."""
    proc, client = node
    sigma = {"RBY1": 3.0, "RBX2": -2.0}   # combined-slip coefficients the shipped refit does not name
    a, b = _serve_variant(proc, client, "widened", 6, 1_850_000_000_000_000_000, refit_sigma=sigma)
    assert load_fusion(MODEL_DIR[0] / "widened.safetensors", _node_model()).refit_sigma == sigma
    assert all(x["fused"] == y["fused"] for x, y in zip(a, b, strict=True))   # sigma only
    gaps = [abs(x["fused_std"][1] - y["fused_std"][1]) for x, y in zip(a, b, strict=True) if x["fused_std"]]
    assert gaps and max(gaps) > 1.0, gaps
