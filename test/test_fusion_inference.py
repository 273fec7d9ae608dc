"""The torch-free serving path equals the torch forward; the single-sample path equals the batch."""
import subprocess
import sys

import numpy as np
import pytest
import torch

from tyre_node.fusion.checkpoint import save_checkpoint
from tyre_node.fusion.features import build_features, force_scale
from tyre_node.fusion.inference import load_fusion

from _fusion_helpers import (
    CONSTANTS,
    net_from_tensors,
    random_model_outputs,
    random_operating_points,
    random_relaxed,
    random_tensors,
)

HIDDEN = (32, 32)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "net.safetensors"
    tensors = random_tensors(11, HIDDEN, weight_scale=1.0)
    save_checkpoint(path, tensors, HIDDEN, {"note": "test"})
    return path, tensors


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(5)
    op = random_operating_points(rng, 3000)
    pac, bru = random_model_outputs(rng, op)
    return op, pac, bru, random_relaxed(rng, op)


def torch_forward(tensors, dtype, op, pac, bru, rel):
    net = net_from_tensors(tensors, HIDDEN, dtype)
    x = torch.as_tensor(build_features(op, pac, bru, rel, CONSTANTS), dtype=dtype)
    S = torch.as_tensor(force_scale(op["Fz"], op["road_friction"]), dtype=dtype)
    with torch.no_grad():
        return net(x, torch.as_tensor(pac, dtype=dtype), S).double().numpy()


def test_numpy_equals_torch_float64(saved, data):
    path, tensors = saved
    fused = load_fusion(path).fuse_batch(*data)
    reference = torch_forward(tensors, torch.float64, *data)
    # same float64 arithmetic in another order: agreement to ~1e-12 of the force scale
    scale = force_scale(data[0]["Fz"], data[0]["road_friction"])[:, None]
    assert np.max(np.abs(fused - reference) / scale) < 1e-12


def test_numpy_equals_torch_float32_training_precision(saved, data):
    path, tensors = saved
    fused = load_fusion(path).fuse_batch(*data)
    reference = torch_forward(tensors, torch.float32, *data)
    scale = force_scale(data[0]["Fz"], data[0]["road_friction"])[:, None]
    # float32 forward: ~1e-6 of the force scale S = mu*Fz
    assert np.max(np.abs(fused - reference) / scale) < 2e-6


class Inp:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_single_sample_path_equals_batch(saved, data):
    fusion = load_fusion(saved[0])
    op, pac, bru, rel = data
    fused = fusion.fuse_batch(op, pac, bru, rel)
    for i in range(0, 3000, 97):
        inp = Inp(**{k: float(v[i]) for k, v in op.items()})
        wrench_p = (pac[i, 0], pac[i, 1], 1.0, 2.0, 3.0, pac[i, 2])   # 6-entry wrench form
        wrench_b = (bru[i, 0], bru[i, 1], 1.0, 2.0, 3.0, bru[i, 2])
        one = fusion.fuse(inp, wrench_p, wrench_b, rel[i, 0], rel[i, 1])
        np.testing.assert_allclose(one, fused[i], rtol=1e-12, atol=1e-9)
        assert fusion.fuse(inp, tuple(pac[i]), tuple(bru[i]), rel[i, 0], rel[i, 1]) == pytest.approx(one, rel=1e-15)


@pytest.mark.parametrize("n", [1, 2, 7, 32])
def test_fuse_many_equals_fuse_per_sample(saved, data, n):
    """The node fuses a wake-up's states in one pass; each row must be what `fuse` gives alone (a
    row of a matrix product depends only on its own features; only the BLAS summation order may
    differ between the vector and the matrix product)."""
    fusion = load_fusion(saved[0])
    op, pac, bru, rel = data
    rows = range(5, 5 + 13 * n, 13)
    samples = [(Inp(**{k: float(v[i]) for k, v in op.items()}), tuple(pac[i]), tuple(bru[i]), rel[i, 0], rel[i, 1])
               for i in rows]
    many = fusion.fuse_many(samples)
    assert len(many) == n
    for sample, fused in zip(samples, many, strict=True):
        scale = max(sample[0].road_friction * sample[0].Fz, 1.0)
        np.testing.assert_allclose(fused, fusion.fuse(*sample), rtol=0, atol=1e-13 * scale)
    # a row's result does not depend on its neighbours or its place in the batch
    np.testing.assert_allclose(fusion.fuse_many(samples[::-1])[::-1], many, rtol=0, atol=1e-13 * 1e4)



def test_serving_imports_no_torch(saved):
    code = ("import sys; from tyre_node.fusion.inference import load_fusion; "
            f"f = load_fusion({str(saved[0])!r}); print(f.sha256); assert 'torch' not in sys.modules")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert len(out.stdout.strip()) == 64
