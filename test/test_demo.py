"""`tyre demo`: orchestration pieces, and a shortened real run (`--quick`) that must leave no process behind.

The quick run drives the real node, simulator driver and trainer over real DDS. While the node's
learned fusion mode has not landed, the demo must stop at the deploy stage with the node's refusal
as its message (xfail); once it has, the whole run must pass and print the live-vs-offline table.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from tyre_node.demo import drive as demo_drive
from tyre_node.demo import main as demo
from tyre_node.demo.live import DiagSample, parse_diagnostics, summary_line
from tyre_node.demo.procs import ChildFailed, ChildProcess, Children

REPO = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", AMENT_PREFIX_PATH=sys.prefix, MPLBACKEND="Agg",
               PYTHONUNBUFFERED="1")
    env.setdefault("ROS_DOMAIN_ID", "15")
    return env


def processes_mentioning(text: str) -> list[tuple[int, str]]:
    """(pid, command line) of every live process whose command line contains `text`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            status = (entry / "status").read_text().splitlines()
            state = next((line for line in status if line.startswith("State:")), "")
        except OSError:
            continue
        if text in cmd and "Z" not in state.split()[1:2]:
            found.append((int(entry.name), cmd))
    return found


# ------------------------------------------------------------------------------------------ driver plan
def test_parse_leg_forms_and_errors() -> None:
    assert demo_drive.parse_leg("random:dry:30:1") == demo_drive.Leg("random", "dry", 30.0, 1)
    assert demo_drive.parse_leg("braking:snow::4") == demo_drive.Leg("braking", "snow", None, 4)
    assert demo_drive.parse_leg("slalom:wet") == demo_drive.Leg("slalom", "wet", None, 0)
    for bad in ("random", ":dry", "random:dry:-1", "random:dry:nan", "a:b:1:2:3"):
        with pytest.raises(ValueError):
            demo_drive.parse_leg(bad)


def test_schedule_keeps_stamps_unique_and_gaps_longer_than_the_transient_reset() -> None:
    legs = [demo_drive.parse_leg(x) for x in ("random:dry:2.5:1", "step_steer:snow::2", "braking:wet:1:3")]
    rate, gap = 200.0, 1.0
    plan = demo_drive.schedule(legs, rate, gap)
    assert [p.samples for p in plan] == [500, 1200, 200]   # step_steer's default is 6 s
    stamps = np.concatenate([p.start_s + np.arange(p.samples) / rate for p in plan])
    assert np.all(np.diff(stamps) > 0)                     # unique and increasing across legs
    for a, b in pairwise(plan):
        assert b.start_s - a.end_s(rate) == pytest.approx(gap, abs=0.5 / rate)
        assert b.start_s * rate == pytest.approx(round(b.start_s * rate), abs=1e-9)


# ------------------------------------------------------------------------------------------ live view
def _diag_array(rmse_by_wheel: dict[str, np.ndarray], windows: dict[str, int]):
    """A DiagnosticArray built by the node's own diagnostics code (real message, real key names)."""
    from builtin_interfaces.msg import Time

    from tyre_node.core.models import ModelInfo
    from tyre_node.ros import diagnostics as diag
    info = ModelInfo("t.tir", "a" * 64, 111, "learned", "derived", False, "b" * 64, 3)
    statuses = []
    for wheel, errors in rmse_by_wheel.items():
        tracker = diag.ReferenceTracker(100000)
        for k, err in enumerate(errors):   # err: (model, channel) error of one pair
            zero = (0.0,) * 6
            tracker.add_reference(k, zero)
            tracker.add_output(k, *(tuple(float(v) for v in err[m]) for m in range(3)))
        assert tracker.window_count == windows[wheel]
        stats = diag.WheelStats(inputs=windows[wheel], outputs=windows[wheel])
        statuses.append(diag.wheel_status("/vehicle/tyre_node", wheel, f"wheel_{wheel}", stats, tracker, info,
                                          time.monotonic(), ()))
    statuses.append(diag.node_status("/vehicle/tyre_node", info, 1, "x", None))
    return diag.diagnostic_array(Time(sec=12, nanosec=500_000_000), statuses)


def test_parse_diagnostics_and_the_combined_rmse_equal_the_rmse_over_all_pairs() -> None:
    rng = np.random.default_rng(3)
    windows = {"fl": 40, "fr": 7, "rl": 25, "rr": 1}
    errors = {w: rng.normal(0, 100, size=(n, 3, 6)) for w, n in windows.items()}
    sample = parse_diagnostics(_diag_array(errors, windows), "/vehicle/tyre_node", 1.0)
    assert sample is not None and sample.stamp_s == pytest.approx(12.5)
    assert sample.fusion_method == "learned" and set(sample.wheels) == set(windows)
    assert all(sample.window(w) == n == sample.value(w, "reference_pairs") for w, n in windows.items())
    everything = np.concatenate(list(errors.values()))   # all pairs of all wheels
    for m, model in enumerate(("pacejka", "brush", "fused")):
        for channel, c in (("Fx", 0), ("Fy", 1), ("Mz", 5)):
            expected = math.sqrt(np.mean(everything[:, m, c] ** 2))
            # the node prints 6 significant digits (relative rounding <= 5e-6): exact up to that
            assert sample.combined_rmse(model, channel) == pytest.approx(expected, rel=5e-6)
    assert parse_diagnostics(_diag_array(errors, windows), "/other/node", 1.0) is None


def test_summary_line_shows_speed_lateral_acceleration_and_every_model() -> None:
    from tyre_node.contract import rmse_key
    values = {rmse_key(m, c): str(scale * (i + 1)) for i, m in enumerate(("pacejka", "brush", "fused"))
              for c, scale in (("Fx", 10.0), ("Fy", 20.0), ("Mz", 1.0))}
    values.update(rmse_window="10", input_rate_hz="200.0", dropped="0")
    wheels = {w: dict(values) for w in ("fl", "fr", "rl", "rr")}
    diag = DiagSample(1.0, 3.0, wheels, {"fusion_method": "linear"})
    line = summary_line(12.0, "train", {"t": 3.0, "leg": 1, "speed": 23.4, "ay": -3.21}, diag, ["a/dry", "b/snow"])
    assert "b/snow" in line and "v= 23.4 m/s" in line and "ay= -3.2 m/s2" in line
    assert "pacejka   10/  20" in line and "brush   20/  40" in line and "fused   30/  60" in line
    assert "800 states/s" in line and "\n" not in line
    assert "no diagnostics yet" in summary_line(0.0, "train", {}, None)
    assert "sigma" not in line
    assert "| fused sigma Fx/Fy [N]:   41/  38" in summary_line(12.0, "train", {}, diag, (), (41.2, 37.9, 2.0))


def test_the_one_table_printer_writes_markdown_and_aligned_text() -> None:
    from tyre_node.demo.report import table
    header, rows = ["model", "Fx", "note"], [["a", "1.0", "x"], ["bb", "-22.5", "n/a"], ["c", "-", "y"]]
    assert table(header, rows).splitlines() == ["| model | Fx | note |", "|---|---:|---|", "| a | 1.0 | x |",
                                                "| bb | -22.5 | n/a |", "| c | - | y |"]
    assert table(header, rows, markdown=False).splitlines() == [
        "model     Fx  note", "-" * 18, "a        1.0  x   ", "bb     -22.5  n/a ", "c          -  y   "]
    with pytest.raises(ValueError):
        table(header, [["a row with one cell"]], markdown=False)


def test_a_row_compares_live_and_offline_where_both_exist() -> None:
    from tyre_node.demo.report import Row
    offline = {"Fx": 10.0, "Fy": 100.0, "Mz": 0.0}
    assert Row("m", {"Fx": 11.0, "Fy": 99.0, "Mz": 5.0}, offline).rel_diff() == pytest.approx(0.1)  # Mz: no base
    assert math.isnan(Row("m", {"Fx": math.nan, "Fy": math.nan, "Mz": math.nan}, offline).rel_diff())
    assert math.isnan(Row("m", None, offline).rel_diff())


# ------------------------------------------------------------------------------------------ children
def test_a_child_ignoring_sigint_and_sigterm_is_killed_with_its_whole_group(tmp_path: Path) -> None:
    marker = f"demo-stubborn-{os.getpid()}"
    script = ("import signal, subprocess, sys, time\n"
              "signal.signal(signal.SIGINT, signal.SIG_IGN); signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
              f"subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)', '{marker}'])\n"
              "print('ready', flush=True); time.sleep(60)\n")
    child = ChildProcess("stubborn", [sys.executable, "-c", script, marker], tmp_path / "stubborn.log").start()
    deadline = time.monotonic() + 10
    while "ready" not in child.log_tail() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(processes_mentioning(marker)) == 2        # the child and its grandchild
    t0 = time.monotonic()
    code, how = child.stop(grace_s=0.5, term_s=0.5)
    assert how == "SIGKILL" and code == -signal.SIGKILL and time.monotonic() - t0 < 5
    deadline = time.monotonic() + 5  # the orphaned grandchild is reaped by init, not by us
    while processes_mentioning(marker) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert processes_mentioning(marker) == []


def test_children_context_stops_everything_and_reports_a_dead_child(tmp_path: Path) -> None:
    marker = f"demo-sleeper-{os.getpid()}"
    with Children() as children:
        sleeper = children.start(ChildProcess("sleeper", [sys.executable, "-c", "import time; time.sleep(60)",
                                                          marker], tmp_path / "s.log"))
        failing = children.start(ChildProcess("failing", [sys.executable, "-c", "raise SystemExit(3)"],
                                              tmp_path / "f.log"))
        failing.proc.wait(timeout=10)
        with pytest.raises(ChildFailed, match="failing exited unexpectedly with code 3"):
            failing.check_alive()
        assert sleeper.alive()
    assert not sleeper.alive() and processes_mentioning(marker) == []


# ------------------------------------------------------------------------------------------ real runs
def _run_demo(out: Path, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tyre_node", "demo", "--quick", "--skip-intro", "--out", str(out)],
                          cwd=REPO, env=_env(), capture_output=True, text=True, timeout=timeout)


def test_quick_demo_end_to_end_leaves_no_process_behind(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    result = _run_demo(out)
    text = result.stdout + result.stderr
    summary = "\n".join(line for line in text.splitlines() if "it/s]" not in line and "epoch/s" not in line)[-4000:]
    assert processes_mentioning(str(out)) == [], "a child of the demo is still running"
    assert (out / "README.md").exists()
    # the first stages always run for real: recording complete, a checkpoint trained from it
    assert "recorded 6400 of 6400 published wheel states (0 missing)" in text, summary
    assert (out / "fusion" / "demo_fusion.safetensors").exists() and (out / "fusion" / "report.md").exists()
    assert (out / "live_error_training.png").stat().st_size > 10_000
    assert result.returncode == 0, summary
    # the live summary shows the driver's vehicle state (read in-process from the driver thread)
    assert any(" train " in line and "random/dry" in line and " v=" in line for line in text.splitlines()), summary
    assert "switched at run time: fusion.method = learned" in text
    assert "/diagnostics confirm: fusion_method = learned" in text
    assert f"(agree within {100 * demo.LIVE_OFFLINE_TOLERANCE:g} %)" in text
    for model in ("pacejka", "brush", "linear", "sigmoid", "fused (learned)"):
        assert any(line.strip().startswith(model) for line in text.splitlines()), model
    assert (out / "live_error_held_out.png").exists() and (out / "held_out_metrics.json").exists()
    _check_fit_stage(out, text)


def _check_fit_stage(out: Path, text: str) -> None:
    """Stage 7: `tyre fit` on the training bags, the node switched to the fitted file at run time,
    the held-out legs again; base MF, refit MF and fused side by side, live and offline."""
    import json

    from tyre_node.core.profiles import node_physics
    from tyre_node.sim.plant import DEFAULT_SCALING
    fitted = out / "fit" / "fitted.tir"
    assert fitted.exists() and (out / "fit" / "fitted_report.md").exists()
    assert f"pacejka.tir_file = {fitted}" in text and "pacejka.transient = True" in text
    assert "/diagnostics confirm: tir = fitted.tir" in text
    assert "refit MF live vs offline: largest relative difference" in text and "(agree within" in text
    metrics = json.loads((out / "fit_metrics.json").read_text())
    # the sim's plant differs from the node's tyre by DEFAULT_SCALING: the fit finds it (2 %, issue 15)
    for name in ("LMUY", "LKY", "LTR"):
        assert abs(metrics["values"][name] / DEFAULT_SCALING[name] - 1.0) <= 0.02, (name, metrics["values"])
    rows = {r["model"]: r for r in metrics["rows"]}
    assert list(rows) == ["base MF (stage 6)", "base MF, relaxed slips", "refit MF, relaxed slips",
                          "fused (learned, stage 6)"]
    refit, base = rows["refit MF, relaxed slips"], rows["base MF, relaxed slips"]
    for ch in ("Fx", "Fy", "Mz"):
        assert refit["live"][ch] == pytest.approx(refit["offline"][ch], rel=demo.LIVE_OFFLINE_TOLERANCE)
    assert refit["offline"]["Fy"] <= 0.5 * base["offline"]["Fy"], rows
    assert refit["tyre_fit"]["Fy"] <= 0.5 * base["tyre_fit"]["Fy"], rows
    assert metrics["max_live_offline_rel_diff"] <= demo.LIVE_OFFLINE_TOLERANCE
    report = (out / "README.md").read_text()
    assert "## Stage 7: refitting the Magic Formula and switching the node to it" in report
    assert "| refit MF, relaxed slips |" in report
    # the profile the stage writes names the fitted file: what `tyre train --profile` takes
    _, _, tyre, _ = node_physics(out / "fit" / "refit_profile.yaml")
    assert Path(tyre.path) == fitted.resolve()


def test_sigterm_during_recording_stops_the_demo_and_every_child(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.Popen([sys.executable, "-m", "tyre_node", "demo", "--quick", "--skip-intro", "--out", str(out)],
                            cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines = []
    try:
        deadline = time.monotonic() + 60
        for line in proc.stdout:
            lines.append(line)
            if "driving 2 leg(s)" in line or time.monotonic() > deadline:
                break
        assert any("driving 2 leg(s)" in line for line in lines), "".join(lines)
        deadline = time.monotonic() + 20  # until node and driver are both running
        while len(processes_mentioning(str(out))) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(processes_mentioning(str(out))) >= 2
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = "".join(lines) + rest
    assert proc.returncode == 130, text[-2000:]
    assert "interrupted in stage record" in text
    assert processes_mentioning(str(out)) == []
