"""`tyre train` under torchrun with 2 CPU processes (DistributedDataParallel, gloo on loopback)
reaches the same quality as one process on the same bags."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sensor_msgs.msg")

from tyre_node.fusion.simbags import SimBagSpec, write_sim_bags

pytestmark = pytest.mark.timeout(600)

TRAIN = [SimBagSpec("random", 20.0, seed=1, road="dry"), SimBagSpec("step_steer", seed=4, road="snow"),
         SimBagSpec("braking", seed=3, road="dry")]
EVAL = [SimBagSpec("sine_with_dwell", seed=5, road="wet")]


def train_cli(launcher: list[str], bags, held_out, out: Path) -> dict:
    env = {**os.environ, "GLOO_SOCKET_IFNAME": "lo", "OMP_NUM_THREADS": "1", "MASTER_ADDR": "127.0.0.1"}
    cmd = [*launcher, "train", *map(str, bags), "--val", *map(str, held_out), "-o", str(out), "--quiet",
           "--epochs", "40", "--no-report"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=500)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return json.loads(out.with_suffix(".json").read_text())


def test_two_process_ddp_matches_one_process(tmp_path):
    torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent))
    assert torchrun, "torchrun is installed with torch"
    bags = write_sim_bags(tmp_path / "train", TRAIN, internal_rate=500.0)
    held_out = write_sim_bags(tmp_path / "eval", EVAL, internal_rate=500.0)
    single = train_cli([sys.executable, "-m", "tyre_node"], bags, held_out, tmp_path / "one.safetensors")
    ddp = train_cli([torchrun, "--standalone", "--nproc-per-node", "2", "-m", "tyre_node"], bags, held_out,
                    tmp_path / "ddp.safetensors")
    assert ddp["training"]["world_size"] == 2 and single["training"]["world_size"] == 1
    for ch in ("Fx", "Fy"):
        one = single["metrics"]["models"]["fused"][ch]["rmse"]
        two = ddp["metrics"]["models"]["fused"][ch]["rmse"]
        assert two <= 1.15 * one + 2.0, (ch, one, two)   # same quality (different shuffling per rank)
    # and it learned something real on held-out data (a small training set: no acceptance-level bar here)
    assert ddp["metrics"]["models"]["fused"]["Fy"]["rmse"] < 0.85 * single["metrics"]["models"]["pacejka"]["Fy"]["rmse"]
