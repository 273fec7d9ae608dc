"""Parameter values of every type and shape against a real recording node over real DDS (issue 14,
defects 1 and 3).

Every declared parameter is set, one call each, to values of every ROS parameter type (bool,
integer, double, string, byte/bool/integer/double/string arrays) and of awkward shapes: extremes,
NaN and inf, empty and NUL-holding and over-long strings, `~nosuchuser`, a component longer than
NAME_MAX, /proc/x, /dev/null, /dev/zero, a regular file, a FIFO, a file outside the model folders
(/etc/shadow), a relative path climbing out of them, and a file inside them whose content is a
secret. The node must survive every one of them and keep serving, a refusal must never quote a
file's content, model files come only from the allowed folders, a `record.dir` that cannot be
written is refused with a reason while the old recording keeps running, and a value that is
accepted is set back (so each probe meets the node in its starting state).
"""
from __future__ import annotations

import math
import os
import shutil
import time

import pytest

from tyre_node.core.params import PARAMETERS
from tyre_node.resources import package_share

from testing.harness import ForceClient, NodeProcess, diagnostics_values

SECRET = "s3cr3t-line-of-a-private-file"  # noqa: S105 - planted content the node must never echo
GOOD = {"slip_ratio": 0.03, "slip_angle": 0.02, "vertical_load": 4000.0}
TIR = package_share() / "config" / "tyres" / "PacejkaBook_Defaults.tir"


def awkward_values(models, outside) -> list:
    """One value of each type and shape (see module docstring)."""
    return [
        True, False, 0, 1, -1, 2**63 - 1, -2**63, 0.0, -0.0, 1e308, -1e308, math.nan, math.inf, -math.inf,
        5e-324, "", "x" * 5000, "a\0b", "~nosuchuser/bags", "/proc/x", "/dev/null", "/dev/zero",
        "/tmp/" + "n" * 300 + "/bags", "../../../../../../etc/shadow", "/etc/shadow", str(outside),
        str(models / "secret.tir"), str(models / "secret.safetensors"), str(models / "fifo.tir"),
        str(models / "folder.tir"), str(models / "zero.tir"), str(models / "regular_file"),
        [b"\x00", b"\xff"], [True, False], [1, 2**62], [1.5, math.nan], ["a", "b"], ["fl", "fl"], ["a\0"],
    ]


def _recorder(client: ForceClient) -> dict[str, str]:
    diag = diagnostics_values(client.latest_diagnostics(after_ns=time.time_ns(), timeout=5.0))
    return {k: v for k, v in diag["/tyre_node: node"].items() if k.startswith("recorder.")}


@pytest.mark.timeout(300)
def test_no_parameter_value_of_any_type_ends_the_node_or_leaks_a_file(tmp_path):
    models = tmp_path / "models"
    models.mkdir()
    (models / "secret.tir").write_text(f"{SECRET}\n[MODEL]\nFITTYP = 61\n{SECRET} = 1\n")
    (models / "secret.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{\"" + SECRET.encode() + b"\":1}")
    (models / "secret.json").write_text(SECRET)
    os.mkfifo(models / "fifo.tir")
    (models / "folder.tir").mkdir()
    (models / "zero.tir").symlink_to("/dev/zero")
    (models / "regular_file").write_text("not a folder\n")
    outside = tmp_path / "outside.tir"
    shutil.copy(TIR, outside)  # a valid tyre, but outside the folders model files may come from
    bags = tmp_path / "bags"
    args = ["-p", f"record.dir:={bags}", "-p", f"model_dirs:={models}", "-p", "diagnostics.period:=0.2",
            "-p", "wheels:=[fl]", "-p", "fusion.method:=linear"]
    with NodeProcess(args) as proc, ForceClient(wheels=("fl",)) as client:
        client.wait_for_node(proc=proc)
        start = client.get_parameters([p.name for p in PARAMETERS])
        recording = _recorder(client)
        assert recording["recorder.state"] == "recording", recording
        refused, accepted = 0, 0
        t0 = time.monotonic()
        names = [p.name for p in PARAMETERS]
        for value in awkward_values(models, outside):
            # one SetParameters request per value: the node validates each parameter on its own
            try:
                results = client.set_parameters({name: value for name in names}, atomic=False)
            except TimeoutError:
                pytest.fail(f"{value!r}: no answer; node alive: {proc.alive()}\n{proc.log_text()[-2000:]}")
            assert proc.alive(), f"{value!r} ended the node:\n{proc.log_text()[-3000:]}"
            ok = [name for name, r in zip(names, results, strict=True) if r.successful]
            for name, r in zip(names, results, strict=True):
                assert r.successful or (SECRET not in r.reason and "root:" not in r.reason), (name, value, r.reason)
            accepted, refused = accepted + len(ok), refused + len(names) - len(ok)
            if ok:  # set back, so that the next probe meets the starting state
                back = client.set_parameters({name: start[name] for name in ok}, atomic=False)
                assert all(r.successful for r in back), [(n, r.reason) for n, r in zip(ok, back, strict=True)]
        # both paths of a set: an atomic change with one bad value is refused as a whole
        [atomic] = client.set_parameters({"fusion.linear.w": 0.25, "record.dir": "/proc/x"})
        assert not atomic.successful and "/proc/x" in atomic.reason, atomic.reason
        seconds = time.monotonic() - t0
        # model files only from the allowed folders; never a file's content in a reason
        for value, words in ((str(outside), ["outside the folders", "model_dirs"]),
                             ("/etc/shadow", ["outside the folders"]),
                             ("../../../../../../etc/shadow", ["may not climb out"]),
                             (str(models / "secret.tir"), ["secret.tir"]),
                             (str(models / "fifo.tir"), ["not a regular file", "FIFO"])):
            [r] = client.set_parameters({"pacejka.tir_file": value})
            assert not r.successful and all(w in r.reason for w in words), (value, r.reason)
            assert SECRET not in r.reason, r.reason
        # a record.dir that cannot be written is refused with the reason; the old recording goes on
        # (an accepted record.* value above, and its setting back, each started a new one)
        time.sleep(0.5)
        recording = _recorder(client)
        for value in ("~nosuchuser/bags", "/tmp/" + "n" * 300 + "/bags", "/proc/x", "/dev/null",
                      str(models / "regular_file"), ""):
            [r] = client.set_parameters({"record.dir": value})
            assert not r.successful and "record" in r.reason, (value, r.reason)
        # still serving, still recording into the same folder
        client.publish_state("fl", GOOD, stamp_ns=10**9)
        client.wait_until(lambda: client.count("fl", "fused") >= 1, 10, proc, "an answer after the probes")
        after = _recorder(client)
        assert after["recorder.state"] == "recording" and after["recorder.path"] == recording["recorder.path"], after
        print(f"{refused + accepted} parameter values in {seconds:.1f} s: {refused} refused, {accepted} accepted "
              f"(and set back); the node served and recorded throughout")
    code = proc.proc.returncode
    assert code == 0, code
