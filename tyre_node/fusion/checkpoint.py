"""Fusion checkpoints: safetensors weights plus a JSON sidecar; written and read without torch or pickle.

`NAME.safetensors` holds everything that determines the fused output: the MLP weights, the feature
normalisation (`norm.center`, `norm.scale`), the tyre constants the features are relative to
(`tyre.constants` = FNOMIN, R0, NOMPRES) and the guard bounds (`guard.bounds` = B_F, B_M); its
header metadata names the format, the feature list, the outputs and the hidden sizes. So the file's
sha256 (which bags record as provenance) pins the model completely.

`NAME.json` describes it: the weights' sha256, the feature list, the normalisation again (for
people), training-bag hashes, metrics, seed, package/torch/numpy versions.

Loading treats both files as untrusted: size limit, pickle/zip archives refused by their magic
bytes before anything else looks at them (they are never unpickled), the safetensors header checked
by hand before the safetensors library parses it, the sidecar's sha256 compared with the weights,
the feature list compared with the one this code builds, every tensor's name, dtype and shape
checked and every value finite. Any failure raises `CheckpointError` with the reason.
"""
from __future__ import annotations

import hashlib
import json
import os
import stat
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from tyre_node.fusion.features import FEATURES, NET_OUTPUTS, OUTPUTS

FORMAT = "tyre_node.fusion/1"
ARCHITECTURE = "mf_gain_and_residual/mirror_average/tanh_mlp"
MAX_CHECKPOINT_BYTES = 64 * 1024 * 1024
MAX_HEADER_BYTES = 1024 * 1024
MAX_HIDDEN_WIDTH = 4096
MAX_HIDDEN_LAYERS = 8
CONSTANT_TENSORS: dict[str, tuple[int, ...]] = {
    "norm.center": (len(FEATURES),),
    "norm.scale": (len(FEATURES),),
    "tyre.constants": (3,),  # FNOMIN, R0, NOMPRES
    "guard.bounds": (2,),    # B_F, B_M
}
_PICKLE_OR_ZIP = (b"\x80", b"PK\x03\x04", b"PK\x05\x06")


class CheckpointError(ValueError):
    """A checkpoint that cannot be served; the message says which file and why."""


@dataclass(frozen=True)
class Checkpoint:
    """A validated checkpoint: float64 tensors, header metadata, the sidecar and the weights' hash."""
    path: Path
    tensors: dict[str, np.ndarray]
    hidden: tuple[int, ...]
    sha256: str
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def features(self) -> tuple[str, ...]:
        return FEATURES


def sidecar_path(path: Path | str) -> Path:
    return Path(path).with_suffix(".json")


def mlp_shapes(hidden: tuple[int, ...]) -> dict[str, tuple[int, ...]]:
    """Expected MLP tensor shapes (torch Linear layout: weight is (out, in))."""
    sizes = (len(FEATURES), *hidden, len(NET_OUTPUTS))
    shapes: dict[str, tuple[int, ...]] = {}
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        shapes[f"mlp.{2 * i}.weight"] = (n_out, n_in)
        shapes[f"mlp.{2 * i}.bias"] = (n_out,)
    return shapes


def save_checkpoint(path: Path | str, tensors: Mapping[str, np.ndarray], hidden: tuple[int, ...],
                    info: Mapping[str, Any]) -> Checkpoint:
    """Write NAME.safetensors and NAME.json atomically; returns the checkpoint as `load_checkpoint` sees it."""
    from safetensors.numpy import save

    path = Path(path)
    if path.suffix != ".safetensors":
        raise CheckpointError(f"{path}: a checkpoint file name must end in .safetensors")
    expected = {**mlp_shapes(tuple(hidden)), **CONSTANT_TENSORS}
    if set(tensors) != set(expected):
        raise CheckpointError(f"{path}: tensors {sorted(tensors)} differ from {sorted(expected)}")
    arrays = {k: np.ascontiguousarray(v, dtype=np.float32 if k.startswith("mlp.") else np.float64)
              for k, v in tensors.items()}
    metadata = {"format": FORMAT, "architecture": ARCHITECTURE, "features": json.dumps(list(FEATURES)),
                "outputs": json.dumps(list(OUTPUTS)), "hidden": json.dumps(list(hidden))}
    blob = save(arrays, metadata=metadata)
    digest = hashlib.sha256(blob).hexdigest()
    sidecar = {"format": FORMAT, "weights_file": path.name, "weights_sha256": digest,
               "features": list(FEATURES), "outputs": list(OUTPUTS), "hidden": list(hidden), **info}
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_atomic(path, blob)
    _write_atomic(sidecar_path(path), (json.dumps(sidecar, indent=2, sort_keys=False) + "\n").encode())
    return load_checkpoint(path)


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def load_checkpoint(path: Path | str) -> Checkpoint:
    """Read and validate a checkpoint (module docstring); raises `CheckpointError` with the reason."""
    path = Path(path)
    blob = _read_bounded(path)
    header = _parse_header(path, blob)
    metadata = header.get("__metadata__")
    if not isinstance(metadata, dict):
        raise CheckpointError(f"{path}: no tyre_node metadata in the safetensors header")
    _check_metadata(path, metadata)
    hidden = _parse_hidden(path, metadata.get("hidden"))
    tensors = _load_tensors(path, blob)
    _check_tensors(path, tensors, hidden)
    digest = hashlib.sha256(blob).hexdigest()
    info = _read_sidecar(path, digest)
    return Checkpoint(path, {k: v.astype(np.float64) for k, v in tensors.items()}, hidden, digest, info)


def _read_bounded(path: Path) -> bytes:
    if path.suffix != ".safetensors":
        raise CheckpointError(f"{path}: not a .safetensors file (only safetensors checkpoints are loaded)")
    blob = _read_regular_file(path, path)
    if blob.startswith(_PICKLE_OR_ZIP):
        raise CheckpointError(f"{path}: this is a pickle or zip archive (e.g. torch.save output) renamed to "
                              ".safetensors; refused, it is never unpickled")
    return blob


def _read_regular_file(path: Path, what: Path) -> bytes:
    """At most MAX_CHECKPOINT_BYTES of a regular file. Opened non-blocking and checked with fstat on
    the open descriptor, so a FIFO or device (even behind a symlink) is refused at once, and the read
    is bounded even if the file grows after the check."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as err:
        raise CheckpointError(f"{what}: cannot read: {err.strerror or err}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise CheckpointError(f"{what}: not a regular file (a FIFO, device or folder is never read)")
        if st.st_size > MAX_CHECKPOINT_BYTES:
            raise CheckpointError(f"{what}: {st.st_size} bytes is larger than the {MAX_CHECKPOINT_BYTES} byte limit")
        with os.fdopen(fd, "rb", closefd=True) as stream:
            fd = -1
            blob = stream.read(MAX_CHECKPOINT_BYTES + 1)
    except OSError as err:
        raise CheckpointError(f"{what}: cannot read: {err.strerror or err}") from None
    finally:
        if fd >= 0:
            os.close(fd)
    if len(blob) > MAX_CHECKPOINT_BYTES:
        raise CheckpointError(f"{what}: larger than the {MAX_CHECKPOINT_BYTES} byte limit")
    return blob


def _parse_header(path: Path, blob: bytes) -> dict[str, Any]:
    if len(blob) < 8:
        raise CheckpointError(f"{path}: truncated ({len(blob)} bytes, no safetensors header)")
    (n,) = struct.unpack("<Q", blob[:8])
    if n < 2 or n > MAX_HEADER_BYTES or 8 + n > len(blob):
        raise CheckpointError(f"{path}: corrupt or truncated safetensors header (declares {n} bytes, "
                              f"file has {len(blob)})")
    try:
        header = json.loads(blob[8:8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{path}: corrupt safetensors header: {err}") from None
    except RecursionError:
        raise CheckpointError(f"{path}: corrupt safetensors header: JSON nested too deeply") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: corrupt safetensors header (not a JSON object)")
    return header


def _check_metadata(path: Path, metadata: dict[str, Any]) -> None:
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {metadata.get('format')!r} is not {FORMAT!r}")
    if metadata.get("architecture") != ARCHITECTURE:
        raise CheckpointError(f"{path}: architecture {metadata.get('architecture')!r} is not {ARCHITECTURE!r}")
    for key, ours in (("features", FEATURES), ("outputs", OUTPUTS)):
        try:
            theirs = json.loads(metadata.get(key, "null"))
        except (TypeError, json.JSONDecodeError):
            theirs = None
        if theirs != list(ours):
            raise CheckpointError(f"{path}: incompatible {key}: the checkpoint has {theirs}, "
                                  f"this tyre_node builds {list(ours)}")


def _parse_hidden(path: Path, text: Any) -> tuple[int, ...]:
    try:
        hidden = json.loads(text)
    except (TypeError, json.JSONDecodeError):
        hidden = None
    if (not isinstance(hidden, list) or not 1 <= len(hidden) <= MAX_HIDDEN_LAYERS
            or not all(isinstance(h, int) and 1 <= h <= MAX_HIDDEN_WIDTH for h in hidden)):
        raise CheckpointError(f"{path}: invalid hidden layer sizes {text!r}")
    return tuple(hidden)


def _load_tensors(path: Path, blob: bytes) -> dict[str, np.ndarray]:
    from safetensors.numpy import load

    try:
        return load(blob)
    except Exception as err:  # noqa: BLE001 — safetensors raises several types for malformed files
        raise CheckpointError(f"{path}: corrupt safetensors data: {err}") from None


def _check_tensors(path: Path, tensors: dict[str, np.ndarray], hidden: tuple[int, ...]) -> None:
    expected = {**mlp_shapes(hidden), **CONSTANT_TENSORS}
    if set(tensors) != set(expected):
        missing, extra = sorted(set(expected) - set(tensors)), sorted(set(tensors) - set(expected))
        raise CheckpointError(f"{path}: wrong tensors (missing {missing}, unexpected {extra})")
    for name, shape in expected.items():
        t = tensors[name]
        if t.dtype not in (np.float32, np.float64):
            raise CheckpointError(f"{path}: tensor {name} has dtype {t.dtype}, expected float32/float64")
        if tuple(t.shape) != shape:
            raise CheckpointError(f"{path}: tensor {name} has shape {tuple(t.shape)}, expected {shape}")
        if not np.all(np.isfinite(t)):
            raise CheckpointError(f"{path}: tensor {name} holds NaN or inf")
    if np.any(tensors["norm.scale"] <= 0) or np.any(tensors["tyre.constants"] <= 0) \
            or np.any(tensors["guard.bounds"] <= 0):
        raise CheckpointError(f"{path}: normalisation scale, tyre constants and guard bounds must be > 0")


def _read_sidecar(path: Path, digest: str) -> dict[str, Any]:
    side = sidecar_path(path)
    try:
        blob = _read_regular_file(side, side)
    except CheckpointError as err:
        raise CheckpointError(f"{path}: its metadata {side.name} cannot be read: {err}") from None
    try:
        info = json.loads(blob.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise CheckpointError(f"{side}: metadata is not UTF-8 text: {err}") from None
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{side}: corrupt JSON metadata: {err}") from None
    except RecursionError:
        raise CheckpointError(f"{side}: corrupt JSON metadata: nested too deeply") from None
    if not isinstance(info, dict):
        raise CheckpointError(f"{side}: metadata is not a JSON object")
    if info.get("weights_sha256") != digest:
        raise CheckpointError(f"{path}: sha256 {digest[:12]}... does not match {side.name} "
                              f"({str(info.get('weights_sha256'))[:12]}...): weights modified or metadata stale")
    if info.get("features") != list(FEATURES):
        raise CheckpointError(f"{side}: feature list {info.get('features')} differs from the weights'")
    return info
