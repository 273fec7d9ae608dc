"""Checkpoint round trip, and every kind of bad file refused with a CheckpointError naming why."""
import json
import pickle  # noqa: TID251 — writes hostile pickles to prove the loader refuses them
import struct

import numpy as np
import pytest
import torch

from tyre_node.fusion.checkpoint import CheckpointError, load_checkpoint, save_checkpoint, sidecar_path
from tyre_node.fusion.features import FEATURES
from tyre_node.fusion.inference import load_fusion

from _fusion_helpers import random_tensors

HIDDEN = (16, 8)


@pytest.fixture
def ckpt(tmp_path):
    path = tmp_path / "model.safetensors"
    tensors = random_tensors(2, HIDDEN)
    save_checkpoint(path, tensors, HIDDEN, {"metrics": {"fused": 1.0}, "training": {"bags": []}})
    return path, tensors


def test_round_trip(ckpt):
    path, tensors = ckpt
    loaded = load_checkpoint(path)
    assert loaded.hidden == HIDDEN
    for name, value in tensors.items():
        np.testing.assert_array_equal(loaded.tensors[name], np.asarray(value, dtype=loaded.tensors[name].dtype))
    info = json.loads(sidecar_path(path).read_text())
    assert info["features"] == list(FEATURES)
    assert info["weights_sha256"] == loaded.sha256
    assert info["metrics"] == {"fused": 1.0}
    assert load_fusion(path).sha256 == loaded.sha256


def expect_refused(path, *words):
    with pytest.raises(CheckpointError) as err:
        load_fusion(path)
    message = str(err.value)
    for w in words:
        assert w in message, message
    return message


def test_truncated_file(ckpt):
    path, _ = ckpt
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    expect_refused(path, "corrupt")
    path.write_bytes(data[:5])
    expect_refused(path, "truncated")


def test_modified_weights_fail_the_hash(ckpt):
    path, _ = ckpt
    data = bytearray(path.read_bytes())
    data[-3] ^= 0x40  # one bit of a weight
    path.write_bytes(bytes(data))
    expect_refused(path, "sha256", "does not match")


def test_missing_or_corrupt_sidecar(ckpt):
    path, _ = ckpt
    side = sidecar_path(path)
    side.write_text("{not json")
    expect_refused(path, "corrupt JSON")
    side.unlink()
    expect_refused(path, "cannot be read")


def test_pickle_renamed_is_refused_without_unpickling(tmp_path):
    marker = tmp_path / "unpickled"

    class Boom:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    for name, blob in (("pickle.safetensors", pickle.dumps({"w": Boom()})), ("torchsave.safetensors", None)):
        path = tmp_path / name
        if blob is None:
            torch.save({"mlp.0.weight": torch.zeros(2, 2)}, path)
        else:
            path.write_bytes(blob)
        expect_refused(path, "pickle", "never unpickled")
    assert not marker.exists()


def test_wrong_feature_list(ckpt, tmp_path):
    from safetensors.numpy import load, save

    path, _ = ckpt
    tensors = load(path.read_bytes())
    header = json.loads(path.read_bytes()[8:8 + struct.unpack("<Q", path.read_bytes()[:8])[0]])
    meta = header["__metadata__"]
    meta["features"] = json.dumps(list(FEATURES[:-1]) + ["something_else"])
    path.write_bytes(save(tensors, metadata=meta))
    _fix_sidecar_hash(path)
    expect_refused(path, "incompatible features")


def test_wrong_shapes(ckpt):
    from safetensors.numpy import load, save

    path, _ = ckpt
    raw = path.read_bytes()
    meta = json.loads(raw[8:8 + struct.unpack("<Q", raw[:8])[0]])["__metadata__"]
    tensors = load(raw)
    tensors["mlp.0.weight"] = np.zeros((16, len(FEATURES) + 1), np.float32)
    path.write_bytes(save(tensors, metadata=meta))
    _fix_sidecar_hash(path)
    expect_refused(path, "mlp.0.weight", "shape")
    tensors = load(raw)
    del tensors["guard.bounds"]
    path.write_bytes(save(tensors, metadata=meta))
    _fix_sidecar_hash(path)
    expect_refused(path, "missing", "guard.bounds")


def test_non_finite_and_non_positive_values(ckpt):
    from safetensors.numpy import load, save

    path, _ = ckpt
    raw = path.read_bytes()
    meta = json.loads(raw[8:8 + struct.unpack("<Q", raw[:8])[0]])["__metadata__"]
    tensors = load(raw)
    tensors["mlp.2.bias"] = np.full_like(tensors["mlp.2.bias"], np.nan)
    path.write_bytes(save(tensors, metadata=meta))
    _fix_sidecar_hash(path)
    expect_refused(path, "NaN")
    tensors = load(raw)
    tensors["norm.scale"][0] = 0.0
    path.write_bytes(save(tensors, metadata=meta))
    _fix_sidecar_hash(path)
    expect_refused(path, "must be > 0")


def test_not_a_safetensors_name_or_file(tmp_path):
    expect_refused(tmp_path / "missing.safetensors", "cannot read")
    other = tmp_path / "model.pt"
    other.write_bytes(b"abc")
    expect_refused(other, "not a .safetensors file")
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(struct.pack("<Q", 10**9) + b"{}")
    expect_refused(garbage, "header")


def test_save_refuses_incomplete_tensors(tmp_path):
    tensors = random_tensors(1, HIDDEN)
    del tensors["norm.center"]
    with pytest.raises(CheckpointError):
        save_checkpoint(tmp_path / "x.safetensors", tensors, HIDDEN, {})


def _fix_sidecar_hash(path):
    """Make the sidecar match the rewritten weights, so that only the intended fault remains."""
    import hashlib

    side = sidecar_path(path)
    info = json.loads(side.read_text())
    info["weights_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    side.write_text(json.dumps(info))


def test_the_same_checkpoint_is_the_same_file_in_two_processes(tmp_path):
    """safetensors writes its metadata in a random order per process (safetensors#584); the saved file,
    whose sha256 is the checkpoint's identity, must not depend on it."""
    import subprocess
    import sys
    from pathlib import Path

    script = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
              "from pathlib import Path\n"
              "from _fusion_helpers import random_tensors\n"
              "from tyre_node.fusion.checkpoint import save_checkpoint\n"
              f"save_checkpoint(Path(sys.argv[1]), random_tensors(0, {HIDDEN!r}), {HIDDEN!r}, "
              "{'metrics': {}}, refit={'LMUX': 0.9, 'LKX': 1.1}, shrinkage=(None, 1.0, None))\n")
    blobs = []
    for k in range(3):
        path = tmp_path / f"c{k}.safetensors"
        subprocess.run([sys.executable, "-c", script, str(path)], check=True)
        blobs.append(path.read_bytes())
        load_checkpoint(path)
    assert blobs[0] == blobs[1] == blobs[2]

