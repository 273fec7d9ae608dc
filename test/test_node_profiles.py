"""Profiles (ROS params files), diagnostics content and clean shutdown, with real node processes
over loopback DDS."""
from __future__ import annotations

import hashlib
import math
import os
import shutil
import signal
import subprocess
import sys
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

import numpy as np
import pytest
import yaml

from tyre_node.fusion.inference import load_fusion
from tyre_node.physics import wheel
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.resources import package_share

SHARE = package_share()
CONFIG = SHARE / "config"
BOOK = CONFIG / "tyres" / "PacejkaBook_Defaults.tir"
MF61 = CONFIG / "tyres" / "MagicFormula61_Paramerters.tir"
CHECKPOINT = CONFIG / "fusion" / "default.safetensors"
WHEELS = ("fl", "fr", "rl", "rr")
MODELS = ("pacejka", "brush", "fused")


def started(ros_args, wheels=WHEELS, cwd=None):
    from testing.harness import ForceClient, NodeProcess
    proc = NodeProcess(ros_args, cwd=cwd).start()
    client = ForceClient(wheels)
    try:
        client.wait_for_node(proc=proc)
    except BaseException:
        client.close()
        proc.kill()
        raise
    return proc, client


def stop(proc, client, sig=signal.SIGINT):
    client.close()
    code, seconds = proc.stop(sig, timeout=5.0)
    proc.kill()
    return code, seconds


def recordings(folder):
    """The closed recordings (rosbag2 folders) below `folder`."""
    from tyre_node.bag.reader import BagReader
    readers = [BagReader(p) for p in sorted(folder.iterdir()) if p.is_dir()] if folder.is_dir() else []
    return [r for r in readers if r.closed_cleanly]


def default_profile_values():
    return yaml.safe_load((CONFIG / "tyre_node.yaml").read_text())["/**"]["ros__parameters"]


def steady(model, ch):
    """Physics-layer outputs for one state evaluated on its own (no transient history)."""
    inp = wheel.WheelInput(Fz=ch["vertical_load"], kappa=ch["slip_ratio"], alpha=ch["slip_angle"],
                           gamma=ch.get("inclination_angle", 0.0), Vx=ch.get("longitudinal_speed"),
                           P=ch.get("pressure"), road_friction=ch.get("road_friction", 1.0))
    return wheel.step(model, wheel.WheelState(), inp, 0)


def model_of(tir, use_mode=111):
    return wheel.WheelModel(MagicFormula(read_tir(tir), use_mode=use_mode), brush="derived",
                            max_gap_s=0.1, relaxation="nonlinear")  # the default profile's


def learned_fused(model, fusion, ch, out):
    """The learned fusion's wrench for `ch`, as the node computes force/fused: the Magic Formula's
    when the state carries no road_friction (issue 16 item 3)."""
    if "road_friction" not in ch:
        return np.asarray(out.pacejka)
    inp = wheel.WheelInput(Fz=ch["vertical_load"], kappa=ch["slip_ratio"], alpha=ch["slip_angle"],
                           gamma=0.0, Vx=model.default_vx, P=model.default_pressure, phit=0.0,
                           road_friction=1.0, omega=None)
    fx, fy, mz = fusion.fuse(inp, out.pacejka, out.brush, *out.fusion_slips)
    p = out.pacejka
    return np.array((fx, fy, p[2], p[3], p[4], mz))


def test_built_in_defaults_are_the_default_profile():
    """A node started with no params file behaves like config/tyre_node.yaml (issues 4, 6)."""
    from tyre_node.core.params import default_values
    profile = default_profile_values()
    assert profile == default_values()
    assert profile["record.enabled"] is True and profile["fusion.method"] == "learned"
    assert profile["fusion.checkpoint"] == "fusion/default.safetensors"


@pytest.mark.timeout(60)
def test_default_profile_and_diagnostics_content():
    from testing.harness import diagnostics_values
    proc, client = started(["--params-file", str(CONFIG / "tyre_node.yaml"),
                            "-p", "diagnostics.period:=0.3"])
    try:
        model = model_of(BOOK)
        fusion = load_fusion(CHECKPOINT, model_of(BOOK))
        rng = np.random.default_rng(11)
        states, refs, outs = [], [], []
        for k in range(40):
            ch = {"slip_ratio": float(rng.uniform(-0.2, 0.2)),
                  "slip_angle": float(rng.uniform(-0.1, 0.1)),
                  "vertical_load": float(rng.uniform(2000, 6000))}
            if k % 10 == 0:
                ch["slip_ratio"] = 1.8  # beyond KPUMAX = 1.5: clamped by the limit checks, flagged
            stamp = (k + 1) * 10**9
            out = steady(model, ch)
            ref = tuple(v + d for v, d in zip(out.pacejka, (150.0, -80.0, 0.0, 0.0, 0.0, 4.0), strict=True))
            states.append((ch, stamp))
            refs.append((ref, stamp))
            outs.append(out)
        for i, ((ch, stamp), (ref, _)) in enumerate(zip(states, refs, strict=True)):
            if i % 2:  # half the references before their state, half after: pairing by stamp
                client.publish_reference("fl", stamp, ref)
                client.publish_state("fl", ch, stamp)
            else:
                client.publish_state("fl", ch, stamp)
                client.publish_reference("fl", stamp, ref)
        client.publish_reference("fl", 999 * 10**9, (1e6,) * 6)  # no state with this stamp
        for _ in range(3):
            client.publish_state("fl", {"slip_ratio": 0.0, "slip_angle": 0.0, "vertical_load": -5.0})
        client.publish_state("fl", {"slip_ratio": 0.0, "vertical_load": 100.0})
        client.wait_until(lambda: client.count("fl", "fused") >= 40, 10, proc, "outputs")

        def counted_all(d: dict[str, dict[str, str]]) -> bool:
            wheel = d.get("/tyre_node: wheel fl", {})
            return int(wheel.get("inputs", 0)) >= 44 and int(wheel.get("references", 0)) >= 41
        diag = diagnostics_values(client.wait_for_diagnostics(counted_all, 10, proc, "every state and reference"))
        fl = diag["/tyre_node: wheel fl"]
        node = diag["/tyre_node: node"]
        sha = hashlib.sha256(BOOK.read_bytes()).hexdigest()
        for status in (fl, node):
            assert status["tir"] == "PacejkaBook_Defaults.tir"
            assert status["tir_sha256"] == sha[:12]
            assert status["fusion_method"] == "learned" and status["use_mode"] == "111"
        assert node["checkpoint_sha256"] == fusion.sha256[:12]
        assert int(fl["inputs"]) == 44 and int(fl["outputs"]) == 40
        assert int(fl["dropped.negative_load"]) == 3 and int(fl["dropped.missing_channel"]) == 1
        assert int(fl["dropped"]) == 4
        assert int(fl["limited"]) == sum(o.limited for o in outs) == 4
        assert int(fl["reference_pairs"]) == 40 and int(fl["references"]) == 41
        for m in MODELS:
            for c_name, c in (("Fx", 0), ("Fy", 1), ("Mz", 5)):
                errs = []
                for (ch, _), o, (ref, _) in zip(states, outs, refs, strict=True):
                    p, b = np.asarray(o.pacejka), np.asarray(o.brush)
                    value = {"pacejka": p, "brush": b,
                             "fused": learned_fused(model, fusion, ch, o)}[m][c]
                    errs.append(value - ref[c])
                expected = math.sqrt(np.mean(np.square(errs)))
                got = float(fl[f"rmse.{m}.{c_name}"])
                assert math.isclose(got, expected, rel_tol=1e-5, abs_tol=1e-9), (m, c_name)
        assert math.isclose(float(fl["rmse.pacejka.Fx"]), 150.0, rel_tol=1e-5)
        assert fl["rmse.pacejka.Fx"] and diag["/tyre_node: wheel fr"]["rmse.pacejka.Fx"] == ""
        assert node["model_switches"] == "0" and node["recorder.state"] == "recording"
        assert node["recorder.path"].startswith(str(proc.record_dir))  # the harness's, not bags/
        assert float(fl["input_rate_hz"]) >= 0.0
    finally:
        code, seconds = stop(proc, client)
    assert code == 0 and seconds < 5.0
    [bag] = recordings(proc.record_dir)
    assert bag.topics["/wheels/fl/force/fused"].count == 40
    assert bag.provenance["checkpoint_sha256"] == fusion.sha256
    proc.cleanup()


@pytest.mark.timeout(60)
def test_no_params_file_serves_the_default_checkpoint_from_any_folder(tmp_path):
    """No params file, started elsewhere: the checkpoint and .tir resolve via the package share,
    not the working directory, and recording goes to record.dir under the working directory."""
    from testing.harness import diagnostics_values
    proc, client = started(["-p", "wheels:=[fl]", "-p", "record.dir:=bags",
                            "-p", "diagnostics.period:=0.3"], wheels=("fl",), cwd=str(tmp_path))
    try:
        values = client.get_parameters(list(default_profile_values()))
        expected = {**default_profile_values(), "wheels": ["fl"], "diagnostics.period": 0.3}
        assert {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in values.items()} \
            == expected
        model, fusion = model_of(BOOK), load_fusion(CHECKPOINT, model_of(BOOK))
        chs = [{"slip_ratio": 0.08, "slip_angle": -0.05, "vertical_load": 3500.0},
               {"slip_ratio": -0.15, "slip_angle": 0.1, "vertical_load": 5200.0}]
        for k, ch in enumerate(chs):
            client.publish_state("fl", ch, (k + 1) * 10**9)
        client.wait_until(lambda: client.count("fl", "fused") == len(chs), 10, proc, "outputs")
        got = client.snapshot()[("fl", "fused")]
        for ch, r in zip(chs, got, strict=True):
            expected_fused = learned_fused(model, fusion, ch, steady(model, ch))
            np.testing.assert_allclose(r.values, expected_fused, rtol=1e-12, atol=1e-9)
        node = diagnostics_values(client.latest_diagnostics(after_ns=time.time_ns(), timeout=3))[
            "/tyre_node: node"]
        assert node["fusion_method"] == "learned" and node["checkpoint_sha256"] == fusion.sha256[:12]
    finally:
        code, _ = stop(proc, client)
    assert code == 0, proc.log_text()
    proc.cleanup()
    [bag] = recordings(tmp_path / "bags")
    assert bag.topics["/wheels/fl/state"].count == len(chs)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("profile, tir, method, mu", [
    ("profiles/wet.yaml", BOOK, "linear", 0.6),
    ("profiles/mf61_tyre.yaml", MF61, "sigmoid", 1.0),
])
def test_profiles_load_and_serve(profile, tir, method, mu):
    from testing.harness import diagnostics_values
    proc, client = started(["--params-file", str(CONFIG / profile), "-p", "diagnostics.period:=0.3"],
                           cwd="/")  # relative paths must not depend on the working directory
    try:
        ch = {"slip_ratio": 0.12, "slip_angle": 0.04, "vertical_load": 4000.0}
        client.publish_state("fr", ch, 10**9)
        client.wait_until(lambda: all(client.count("fr", m) == 1 for m in MODELS), 10, proc,
                          "an output of every model")  # three topics: any arrival order
        got = client.snapshot()
        expected = steady(model_of(tir), {**ch, "road_friction": mu})
        assert got[("fr", "pacejka")][0].values == expected.pacejka
        assert got[("fr", "brush")][0].values == expected.brush
        if mu != 1.0:
            dry = steady(model_of(tir), ch)
            assert abs(expected.pacejka[0]) < abs(dry.pacejka[0])
        diag = diagnostics_values(client.latest_diagnostics(after_ns=time.time_ns(), timeout=3))
        assert diag["/tyre_node: node"]["tir"] == tir.name
        assert diag["/tyre_node: node"]["fusion_method"] == method
    finally:
        code, seconds = stop(proc, client, signal.SIGTERM)
    assert code == 0 and seconds < 5.0


@pytest.mark.timeout(60)
def test_relative_paths_resolve_against_the_profile_folder(tmp_path):
    from testing.harness import diagnostics_values
    folder = tmp_path / "my_profiles"
    folder.mkdir()
    shutil.copy(MF61, folder / "my_tyre.tir")
    # another tyre: the default learned checkpoint does not fit it, so the profile picks a method
    (folder / "p.yaml").write_text('/**:\n  ros__parameters:\n    pacejka.tir_file: "my_tyre.tir"\n'
                                   '    fusion.method: "pacejka"\n    diagnostics.period: 0.3\n')
    proc, client = started(["--params-file", str(folder / "p.yaml")], cwd=str(tmp_path))
    try:
        diag = diagnostics_values(client.latest_diagnostics(after_ns=time.time_ns(), timeout=3))
        assert diag["/tyre_node: node"]["tir"] == "my_tyre.tir"
        assert diag["/tyre_node: node"]["tir_sha256"] == hashlib.sha256(MF61.read_bytes()).hexdigest()[:12]
    finally:
        code, _ = stop(proc, client)
    assert code == 0


@pytest.mark.timeout(90)
@pytest.mark.parametrize("body, words", [
    ('pacejka.tir_file: "no_such.tir"', ["pacejka.tir_file", "no_such.tir"]),
    ('fusion.method: "learned"\n    fusion.checkpoint: ""', ["learned", "fusion.checkpoint"]),
    ('fusion.checkpoint: "no_such.safetensors"', ["fusion.checkpoint", "no_such.safetensors"]),
    # the default (learned) checkpoint was trained for the default tyre only
    (f'pacejka.tir_file: "{MF61}"', ["trained for another tyre", MF61.name]),
    ('fusion.method: "magic"', ["fusion.method"]),
    ("fusion.linear.w: 1", ["fusion.linear.w"]),  # an integer where a float is declared
    ("fusion.linear.w: 1.5", ["fusion.linear.w"]),  # out of range
])
def test_bad_profile_exits_2_with_the_reason(tmp_path, body, words):
    profile = tmp_path / "bad.yaml"
    profile.write_text(f"/**:\n  ros__parameters:\n    {body}\n")
    # No wall-clock bound beyond the timeout: the node exits by itself (it never starts serving), and
    # the time it takes is start-up cost, not the behaviour under test. A refusal that needs the MF
    # (another tyre's checkpoint) compiles the numba kernel first, 12-30 s when its cache is cold, and
    # a loaded 2-core machine took more than the old 15 s bound. A hang still fails (the timeout).
    run = subprocess.run([sys.executable, "-m", "tyre_node", "node", "--ros-args", "--params-file",
                          str(profile)], capture_output=True, text=True, timeout=55,
                         cwd=tmp_path)  # were it to start, its recording stays out of the repo
    assert run.returncode == 2, run.stderr + run.stdout
    assert "Traceback" not in run.stderr
    for word in words:
        assert word in run.stderr, run.stderr


@pytest.mark.timeout(60)
def test_shutdown_under_load_exits_0_within_5_s():
    proc, client = started(["-p", "wheels:=[fl]"], wheels=("fl",))
    try:
        for k in range(300):
            client.publish_state("fl", {"slip_ratio": 0.05, "slip_angle": 0.01,
                                        "vertical_load": 3000.0}, (k + 1) * 10**6)
    finally:
        code, seconds = stop(proc, client, signal.SIGINT)
    assert code == 0 and seconds < 5.0, proc.log_text()
    assert "Traceback" not in proc.log_text()


@pytest.mark.timeout(60)
def test_recording_inputs_outputs_diagnostics_parameter_events(tmp_path):
    from tyre_node.bag.reader import BagReader
    bags = tmp_path / "bags"
    proc, client = started(["-p", "wheels:=[fl]", "-p", "record.enabled:=true",
                            "-p", f"record.dir:={bags}", "-p", "diagnostics.period:=0.2"],
                           wheels=("fl",))
    try:
        for k in range(20):
            stamp = (k + 1) * 10**9
            client.publish_state("fl", {"slip_ratio": 0.01 * k, "slip_angle": 0.0,
                                        "vertical_load": 3000.0}, stamp)
            client.publish_reference("fl", stamp, (100.0 * k, 0.0, 3000.0, 0.0, 0.0, 0.0))
        client.wait_until(lambda: client.count("fl", "fused") == 20, 10, proc, "outputs")
        assert client.set_parameters({"fusion.method": "pacejka"})[0].successful
        # wait until the node reports the switch (its post-set callback ran); the /parameter_events
        # message rclpy published with it is the one thing not observable from here
        client.wait_for_diagnostics(lambda d: d.get("/tyre_node: node", {}).get("fusion_method") == "pacejka",
                                    10, proc, "the switch to pacejka")
        received = client.snapshot()
    finally:
        code, _ = stop(proc, client)
    assert code == 0
    folders = [p for p in bags.iterdir() if p.is_dir()]
    assert len(folders) == 1
    reader = BagReader(folders[0])
    assert reader.closed_cleanly
    topics = reader.topics
    counts = {name: t.count for name, t in topics.items()}
    for leaf in ("state", "force/reference", "force/pacejka", "force/brush", "force/fused"):
        assert counts[f"/wheels/fl/{leaf}"] == 20, (leaf, counts)
    assert counts["/diagnostics"] >= 1 and counts["/parameter_events"] >= 1
    prov = reader.provenance
    assert prov["tir_sha256"] == hashlib.sha256(BOOK.read_bytes()).hexdigest()
    assert prov["tir_name"] == BOOK.name and "fusion.method" in prov["parameters"]
    assert reader.attachments[BOOK.name] == BOOK.read_bytes()
    fused = [m.msg for m in reader.messages(["/wheels/fl/force/fused"])]
    recorded = [(m.wrench.force.x, m.wrench.force.y, m.wrench.torque.z) for m in fused]
    live = [(r.values[0], r.values[1], r.values[5]) for r in received[("fl", "fused")]]
    assert recorded == live
    events = [m.msg for m in reader.messages(["/parameter_events"])]
    assert any(p.name == "fusion.method" for e in events for p in e.changed_parameters)
