"""Shared helpers of the fusion tests: random networks, random operating points (no physics needed)."""
from __future__ import annotations

from typing import Any

import numpy as np

from tyre_node.fusion.checkpoint import mlp_shapes
from tyre_node.fusion.features import FEATURES, OPERATING_POINT, TyreConstants, build_features

CONSTANTS = TyreConstants(FNOMIN=4000.0, R0=0.3135, NOMPRES=2.2e5)


def random_operating_points(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {"Fz": rng.uniform(200.0, 9000.0, n), "kappa": rng.uniform(-0.4, 0.4, n),
            "alpha": rng.uniform(-0.25, 0.25, n), "gamma": rng.uniform(-0.08, 0.08, n),
            "Vx": rng.uniform(3.0, 40.0, n), "P": rng.uniform(1.8e5, 2.6e5, n),
            "phit": rng.uniform(-0.05, 0.05, n), "road_friction": rng.uniform(0.2, 1.2, n)}


def random_relaxed(rng: np.random.Generator, op: dict[str, np.ndarray]) -> np.ndarray:
    """(N, 2) relaxed slips near the input slips (a transient lag)."""
    n = len(op["kappa"])
    return np.stack([op["kappa"] * rng.uniform(0.5, 1.0, n), op["alpha"] * rng.uniform(0.5, 1.0, n)], axis=1)


def random_model_outputs(rng: np.random.Generator, op: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(pacejka, brush) as (N, 3) Fx, Fy, Mz: saturating curves of the slips plus noise."""
    muFz = op["road_friction"] * op["Fz"]
    n = len(muFz)
    fx = muFz * np.sin(1.6 * np.arctan(12.0 * op["kappa"]))
    fy = -muFz * np.sin(1.4 * np.arctan(10.0 * op["alpha"]))
    mz = -0.03 * fy * np.cos(np.arctan(8.0 * op["alpha"]))
    pac = np.stack([fx, fy, mz], 1)
    bru = pac * rng.uniform(0.8, 1.2, (n, 3)) + rng.normal(0, 50.0, (n, 3)) * [1, 1, 0.05]
    return pac, bru


def random_tensors(seed: int, hidden: tuple[int, ...] = (16, 16), weight_scale: float = 0.6,
                   force_bound: float = 1.3, moment_bound: float = 0.08, members: int = 3,
                   asymmetry: float = 1.0) -> dict[str, np.ndarray]:
    """A checkpoint's tensors with random (non-zero) weights (the asymmetric heads' scaled by
    `asymmetry`; 0 gives an exactly mirror-symmetric correction) and a normalisation fitted on
    random data."""
    from tyre_node.fusion.features import Normalisation

    rng = np.random.default_rng(seed)
    op = random_operating_points(rng, 512)
    pac, bru = random_model_outputs(rng, op)
    norm = Normalisation.fit(build_features(op, pac, bru, random_relaxed(rng, op), CONSTANTS))
    tensors = {name: (rng.normal(0.0, weight_scale, shape) / np.sqrt(shape[-1])
                      * (asymmetry if name.startswith("asym.") else 1.0)).astype(np.float32)
               for name, shape in mlp_shapes(hidden, members).items()}
    tensors.update({"norm.center": norm.center, "norm.scale": norm.scale,
                    "tyre.constants": np.array([CONSTANTS.FNOMIN, CONSTANTS.R0, CONSTANTS.NOMPRES]),
                    "guard.bounds": np.array([force_bound, moment_bound]),
                    "calibration.std": np.column_stack([rng.uniform(0.5, 2.0, 6), rng.uniform(1.0, 30.0, 6)])})
    return tensors


__all__ = ["CONSTANTS", "FEATURES", "OPERATING_POINT", "random_operating_points", "random_model_outputs",
           "random_relaxed", "random_tensors"]


def net_from_tensors(tensors: dict[str, np.ndarray], hidden: tuple[int, ...], dtype: Any = None,
                     unmeasured: tuple[str, ...] = ()) -> Any:
    """The torch FusionNet holding checkpoint tensors (`train.checkpoint_tensors` the other way), float32
    unless `dtype`: the oracle the numpy inference is held to. torch is imported here, so that the tests
    of this module that need no torch do not load it."""
    import torch

    from tyre_node.fusion.network import FusionNet

    dtype = dtype or torch.float32
    r0 = float(tensors["tyre.constants"][1])
    fb, mb = (float(v) for v in tensors["guard.bounds"])
    members = int(np.shape(tensors["mlp.0.weight"])[0])
    net = FusionNet(tensors["norm.center"], tensors["norm.scale"], r0, fb, mb, hidden, members, unmeasured)
    with torch.no_grad():
        for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
            w.copy_(torch.as_tensor(np.asarray(tensors[f"mlp.{2 * i}.weight"])))
            b.copy_(torch.as_tensor(np.asarray(tensors[f"mlp.{2 * i}.bias"])))
        net.asym_weight.copy_(torch.as_tensor(np.asarray(tensors["asym.weight"])))
        net.asym_bias.copy_(torch.as_tensor(np.asarray(tensors["asym.bias"])))
    net = net.to(dtype)
    if dtype == torch.float64:  # buffers at full precision, not float32 rounded up
        net.center.copy_(torch.as_tensor(tensors["norm.center"], dtype=dtype))
        net.scale.copy_(torch.as_tensor(tensors["norm.scale"], dtype=dtype))
        net.R0.fill_(r0)
        net.force_bound.fill_(fb)
        net.moment_bound.fill_(mb)
    return net


def rewrite_header_entry(path: Any, original: bytes, key: str, value: str | None) -> None:
    """Write the checkpoint bytes `original` to `path` with its header entry `key` set to `value` (None: the
    entry removed, from the sidecar too, as in a checkpoint written before it existed) and the sidecar's
    weights_sha256 updated, so that only the edited entry can make the loader refuse it."""
    import hashlib
    import json

    from safetensors.numpy import load, save

    header = json.loads(original[8:8 + int.from_bytes(original[:8], "little")])["__metadata__"]
    metadata = {k: v for k, v in header.items() if k != key}
    if value is not None:
        metadata[key] = value
    edited = save(load(original), metadata=metadata)
    path.write_bytes(edited)
    sidecar = json.loads(path.with_suffix(".json").read_text())
    if value is None:
        sidecar.pop(key, None)
    sidecar["weights_sha256"] = hashlib.sha256(edited).hexdigest()
    path.with_suffix(".json").write_text(json.dumps(sidecar))


class Refused(str):
    """A `check_header_entry` outcome: the loader refuses the checkpoint with a message matching this."""


def check_header_entry(path: Any, original: bytes, key: str, cases: Any, read: Any) -> None:
    """For each (value, outcome) of `cases`: the checkpoint bytes `original` written to `path` with header entry
    `key` set to value (`rewrite_header_entry`; None: removed); the loader must refuse it for a `Refused`
    outcome, and `read(path)` must equal any other."""
    import pytest

    from tyre_node.fusion.checkpoint import CheckpointError, load_checkpoint

    for value, outcome in cases:
        rewrite_header_entry(path, original, key, value)
        if isinstance(outcome, Refused):
            with pytest.raises(CheckpointError, match=str(outcome)):
                load_checkpoint(path)
        else:
            assert read(path) == outcome, (key, value)
