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

import shutil
import time

import pytest

from tyre_node.core.params import PARAMETERS
from tyre_node.resources import package_share

from fuzz_node import PARAM_SECRET, awkward_parameter_values, probe_parameters, special_model_files
from testing.harness import ForceClient, NodeProcess, diagnostics_values

GOOD = {"slip_ratio": 0.03, "slip_angle": 0.02, "vertical_load": 4000.0}
TIR = package_share() / "config" / "tyres" / "PacejkaBook_Defaults.tir"


def _recorder(client: ForceClient) -> dict[str, str]:
    diag = diagnostics_values(client.latest_diagnostics(after_ns=time.time_ns(), timeout=5.0))
    return {k: v for k, v in diag["/tyre_node: node"].items() if k.startswith("recorder.")}


@pytest.mark.timeout(300)
def test_no_parameter_value_of_any_type_ends_the_node_or_leaks_a_file(tmp_path):
    models = tmp_path / "models"
    models.mkdir()
    special_model_files(models)
    outside = tmp_path / "outside.tir"
    shutil.copy(TIR, outside)  # a valid tyre, but outside the folders model files may come from
    bags = tmp_path / "bags"
    args = ["-p", f"record.dir:={bags}", "-p", f"model_dirs:={models}", "-p", "diagnostics.period:=0.2",
            "-p", "wheels:=[fl]", "-p", "fusion.method:=linear"]
    # cwd: an accepted relative record.dir ("a\0b" reaches the node as "a") records into tmp_path
    with NodeProcess(args, cwd=str(tmp_path)) as proc, ForceClient(wheels=("fl",)) as client:
        client.wait_for_node(proc=proc)
        names = [p.name for p in PARAMETERS]
        start = client.get_parameters(names)
        assert _recorder(client)["recorder.state"] == "recording"
        probe = probe_parameters(client, proc, names, start, awkward_parameter_values(models, outside))
        assert not probe.failures, probe.failures[:5]
        # both paths of a set: an atomic change with one bad value is refused as a whole
        [atomic] = client.set_parameters({"fusion.linear.w": 0.25, "record.dir": "/proc/x"})
        assert not atomic.successful and "/proc/x" in atomic.reason, atomic.reason
        # model files only from the allowed folders; never a file's content in a reason
        for value, words in ((str(outside), ["outside the folders", "model_dirs"]),
                             ("/etc/shadow", ["outside the folders"]),
                             ("../../../../../../etc/shadow", ["may not climb out"]),
                             (str(models / "secret.tir"), ["secret.tir"]),
                             (str(models / "fifo.tir"), ["not a regular file", "FIFO"])):
            [r] = client.set_parameters({"pacejka.tir_file": value})
            assert not r.successful and all(w in r.reason for w in words), (value, r.reason)
            assert PARAM_SECRET not in r.reason, r.reason
        # a record.dir that cannot be written is refused with the reason; the old recording goes on
        # (an accepted record.* value above, and its setting back, each started a new one; the node
        # swapped the last one in before it answered, so the first report from now on names it)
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
        print(f"{probe.refused + probe.accepted} parameter values in {probe.seconds:.1f} s: {probe.refused} refused, "
              f"{probe.accepted} accepted "
              f"(and set back); the node served and recorded throughout")
    code = proc.proc.returncode
    assert code == 0, code
