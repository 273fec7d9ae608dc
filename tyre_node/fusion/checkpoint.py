"""Fusion checkpoints: safetensors weights plus a JSON sidecar; written and read without torch or pickle.

`NAME.safetensors` holds everything that determines the fused output and its uncertainty: the
weights of the K ensemble members (`mlp.<2l>.weight` (K, out, in), `mlp.<2l>.bias` (K, out), and the
asymmetric head `asym.weight` (K, 6, H), `asym.bias` (K, 6)), the feature normalisation
(`norm.center`, `norm.scale`), the tyre constants the features are relative to (`tyre.constants` =
FNOMIN, R0, NOMPRES), the guard bounds (`guard.bounds` = B_F, B_M) and the uncertainty calibration
(`calibration.std` (6, 2): per wrench component Fx, Fy, Fz, Mx, My, Mz the spread scale a >= 0 and
the floor b > 0 of sigma^2 = a^2 var_members + b^2, see `uncertainty.py`); its header metadata
names the format, the feature list, the outputs, the hidden sizes, the number of members, the outputs the
training reference did not measure (`unmeasured`, a JSON list; absent = none: the
fused force is the Magic Formula's for those, `channels.py`) and the refit Magic Formula the network
sits on (`mf_refit`, a JSON map of .tir parameter names to the fitted values, applied to the base
tyre; absent or empty = the base MF, `refit.py`) and the shrinkage of the correction (`shrinkage`,
per output a prior std or null, `uncertainty.fit_shrinkage`) and the slip ratio that MF is evaluated at
(`refit_kappa`: "kinematic", the state's kappa, or "relaxed", the node's kappa'; absent = kinematic, what
every checkpoint before it used, `refit.py`) and the wheel evaluator's slip relaxation the features were
replayed with (`relaxation`: "linear" or "nonlinear", `physics.wheel.WheelModel.relaxation`; absent =
linear; the node refuses to serve a checkpoint with another relaxation than its own) and the factors on
the relaxation lengths of the fused path's slips (`relaxation_scale`, [s_kappa, s_alpha], fitted by
`tyre train`, `relaxation_scale.py`; absent = [1, 1]; the node carries a second slip state at that
scale for the fused force, `physics.wheel`) and the refit's unexcited names (`refit_sigma`, a JSON map of
parameter names to a signed offset from the base value: one standard uncertainty of each name the refit held
because its training data did not excite it, `refit.unexcited_sigma`; absent = none; they add the
parameter term to the fused sigma, `uncertainty.py`). So the file's
sha256 (which bags record as
provenance) pins the model completely.

`NAME.json` describes it: the weights' sha256, the feature list, the normalisation again (for
people), training-bag hashes, metrics, seed, package/torch/numpy versions.

Loading treats both files as untrusted: read without blocking and within a size limit
(`tyre_node.files`), the safetensors header recognised by its structure and checked by hand before
the safetensors library parses it, a file that is not structurally safetensors refused (named as a
pickle or zip archive by its magic bytes; it is never unpickled), the sidecar's sha256 compared with the weights,
the feature list compared with the one this code builds, every tensor's name, dtype and shape
checked and every value finite. Any failure raises `CheckpointError` with the reason.

Saving runs exactly these checks on the encoded bytes *before* anything is written, so a checkpoint
the loader would refuse never reaches the disk; each file is then written to a temporary name,
fsynced and renamed into place.
"""
from __future__ import annotations

import hashlib
import json
import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from tyre_node.files import FileRefused, read_regular_file, write_atomic
from tyre_node.fusion.features import FEATURES, NET_OUTPUTS, OUTPUTS
from tyre_node.physics.transient import RELAXATIONS

FORMAT = "tyre_node.fusion/3"
ARCHITECTURE = "mf_gain_and_residual/mirror_average_plus_asymmetric_head/tanh_mlp_ensemble"
MAX_CHECKPOINT_BYTES = 64 * 1024 * 1024
MAX_HEADER_BYTES = 1024 * 1024
MAX_HIDDEN_WIDTH = 4096
MAX_HIDDEN_LAYERS = 8
MAX_MEMBERS = 64
RELAXATION_SCALE_RANGE = (1 / 16, 16.0)  # a relaxation length 16x off the tyre's is not a tyre's
MAX_REFIT_NAMES = 256
MAX_REFIT_MAGNITUDE = 1.0e9
_REFIT_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,39}")
CONSTANT_TENSORS: dict[str, tuple[int, ...]] = {
    "norm.center": (len(FEATURES),),
    "norm.scale": (len(FEATURES),),
    "tyre.constants": (3,),  # FNOMIN, R0, NOMPRES
    "guard.bounds": (2,),    # B_F, B_M
    "calibration.std": (6, 2),  # per wrench component: spread scale a, floor b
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
    unmeasured: tuple[str, ...] = ()  # outputs the training reference lacked: the fused force is the MF's
    refit: dict[str, float] = field(default_factory=dict)  # the refit MF's values (`refit.py`); {}: the base MF
    # per (Fx, Fy, Mz) the prior std tau of the correction (`uncertainty.fit_shrinkage`); None: not shrunk
    shrinkage: tuple[float | None, ...] = (None, None, None)
    refit_kappa: str = "kinematic"  # the slip ratio the refit MF is evaluated at (`refit.REFIT_KAPPA_CHOICES`)
    relaxation: str = "linear"      # the slip relaxation the features were replayed with (`physics.wheel.RELAXATIONS`)
    relaxation_scale: tuple[float, float] = (1.0, 1.0)  # on the fused path's relaxation lengths (module docstring)
    refit_sigma: dict[str, float] = field(default_factory=dict)  # unexcited names' one-sigma offsets (module docstring)


def sidecar_path(path: Path | str) -> Path:
    return Path(path).with_suffix(".json")


def mlp_shapes(hidden: tuple[int, ...], members: int) -> dict[str, tuple[int, ...]]:
    """Expected network tensor shapes of a `members`-strong ensemble (per member the torch Linear
    layout: weight is (out, in)), with the asymmetric head."""
    sizes = (len(FEATURES), *hidden, len(NET_OUTPUTS))
    shapes: dict[str, tuple[int, ...]] = {}
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        shapes[f"mlp.{2 * i}.weight"] = (members, n_out, n_in)
        shapes[f"mlp.{2 * i}.bias"] = (members, n_out)
    shapes["asym.weight"] = (members, len(NET_OUTPUTS), sizes[-2])
    shapes["asym.bias"] = (members, len(NET_OUTPUTS))
    return shapes


def network_bytes(hidden: tuple[int, ...], members: int) -> int:
    """Bytes of the network's float32 tensors (what dominates a checkpoint's size)."""
    return 4 * sum(int(np.prod(shape)) for shape in mlp_shapes(hidden, members).values())


def _members_of(path: Path, tensors: Mapping[str, np.ndarray]) -> int:
    first = tensors.get("mlp.0.weight")
    if first is None or np.ndim(first) != 3 or not 1 <= np.shape(first)[0] <= MAX_MEMBERS:
        raise CheckpointError(f"{path}: mlp.0.weight must be (members, out, in) with 1..{MAX_MEMBERS} members")
    return int(np.shape(first)[0])


def save_checkpoint(path: Path | str, tensors: Mapping[str, np.ndarray], hidden: tuple[int, ...],
                    info: Mapping[str, Any], unmeasured: tuple[str, ...] = (),
                    refit: Mapping[str, float] | None = None,
                    shrinkage: tuple[float | None, ...] | None = None, refit_kappa: str = "kinematic",
                    relaxation: str = "linear", relaxation_scale: tuple[float, float] = (1.0, 1.0),
                    refit_sigma: Mapping[str, float] | None = None) -> Checkpoint:
    """Validate, then write NAME.safetensors and NAME.json; returns the checkpoint as `load_checkpoint`
    sees it. Raises `CheckpointError`, and writes nothing, when the loader would refuse it."""
    path = Path(path)
    checkpoint, blob, sidecar = encode_checkpoint(path, tensors, hidden, info, unmeasured, refit, shrinkage,
                                                  refit_kappa, relaxation, relaxation_scale, refit_sigma)
    write_checkpoint(path, blob, sidecar)
    return checkpoint


def write_checkpoint(path: Path | str, blob: bytes, sidecar: bytes) -> None:
    """Write the bytes `encode_checkpoint` validated: weights first, then the sidecar, each atomically
    (a crash between the two leaves a pair whose hashes differ, which the loader refuses by name)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, blob)
    write_atomic(sidecar_path(path), sidecar)


def encode_checkpoint(path: Path | str, tensors: Mapping[str, np.ndarray], hidden: tuple[int, ...],
                      info: Mapping[str, Any], unmeasured: tuple[str, ...] = (),
                      refit: Mapping[str, float] | None = None,
                      shrinkage: tuple[float | None, ...] | None = None,
                      refit_kappa: str = "kinematic", relaxation: str = "linear",
                      relaxation_scale: tuple[float, float] = (1.0, 1.0),
                      refit_sigma: Mapping[str, float] | None = None) -> tuple[Checkpoint, bytes, bytes]:
    """(checkpoint as the loader sees it, safetensors bytes, sidecar JSON bytes), validated by the loader's
    own checks, nothing written. Raises `CheckpointError` with the reason the loader would give."""
    from safetensors.numpy import save

    path = Path(path)
    if path.suffix != ".safetensors":
        raise CheckpointError(f"{path}: a checkpoint file name must end in .safetensors")
    members = _members_of(path, tensors)   # a wrong tensor set: the loader's checks below refuse it
    arrays = {k: np.ascontiguousarray(v, dtype=np.float32 if k.startswith(("mlp.", "asym.")) else np.float64)
              for k, v in tensors.items()}
    metadata = {"format": FORMAT, "architecture": ARCHITECTURE, "features": json.dumps(list(FEATURES)),
                "outputs": json.dumps(list(OUTPUTS)), "hidden": json.dumps(list(hidden)),
                "members": json.dumps(members), "unmeasured": json.dumps(list(unmeasured))}
    refit = {str(k): float(v) for k, v in (refit or {}).items()}
    sigma = {str(k): float(v) for k, v in (refit_sigma or {}).items()}
    shrink = [None if t is None else float(t) for t in (shrinkage or (None,) * len(OUTPUTS))]
    try:
        metadata["mf_refit"] = json.dumps(refit, allow_nan=False)
        if sigma:
            metadata["refit_sigma"] = json.dumps(sigma, allow_nan=False)
        metadata["shrinkage"] = json.dumps(shrink, allow_nan=False)
        scale = [float(v) for v in relaxation_scale]
        metadata["relaxation_scale"] = json.dumps(scale, allow_nan=False)
    except ValueError:
        raise CheckpointError(f"{path}: the refit MF, the shrinkage or the relaxation scale holds a non-finite "
                              "value") from None
    for key, value in (("refit_kappa", refit_kappa), ("relaxation", relaxation)):
        metadata[key] = _parse_choice(path, key, value)
    blob = canonical_header(save(arrays, metadata=metadata))
    digest = hashlib.sha256(blob).hexdigest()
    sidecar = {"format": FORMAT, "weights_file": path.name, "weights_sha256": digest,
               "features": list(FEATURES), "outputs": list(OUTPUTS), "hidden": list(hidden),
               "members": members, "unmeasured": list(unmeasured), "mf_refit": refit, "shrinkage": shrink,
               "refit_kappa": refit_kappa, "relaxation": relaxation, "relaxation_scale": scale,
               **({"refit_sigma": sigma} if sigma else {}), **info}
    try:
        text = (json.dumps(sidecar, indent=2, sort_keys=False, allow_nan=False) + "\n").encode()
    except ValueError as err:  # NaN or inf: Python's json would read it back, but it is not JSON
        raise CheckpointError(f"{sidecar_path(path)}: metadata holds a non-finite number ({err})") from None
    checkpoint = _decode(path, blob, lambda d: _parse_sidecar(sidecar_path(path), text, d, path))
    return checkpoint, blob, text


def canonical_header(blob: bytes) -> bytes:
    """The safetensors bytes with the header's keys sorted (the same JSON, the same length).

    Why: safetensors (0.x, through at least the pinned version) writes `__metadata__` in the random
    iteration order of a Rust HashMap (upstream issue safetensors#584), so the same tensors and metadata
    gave files whose sha256 differed between two processes, and the sha256 is the checkpoint's identity
    in bags and /diagnostics. Sorting the keys of the parsed header and writing it back compactly gives
    the same bytes for the same content; the length cannot grow (the same characters, reordered; the
    library's space padding fills the rest), and the loader's checks run on the result."""
    size = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8:8 + size])
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    if len(text) > size:  # not the same content: keep the library's bytes
        return blob
    return blob[:8] + text.ljust(size) + blob[8 + size:]


def load_checkpoint(path: Path | str) -> Checkpoint:
    """Read and validate a checkpoint (module docstring); raises `CheckpointError` with the reason."""
    path = Path(path)
    blob = read_checkpoint_bytes(path)
    return _decode(path, blob, lambda digest: _read_sidecar(path, digest))


def _decode(path: Path, blob: bytes, sidecar: Callable[[str], dict[str, Any]]) -> Checkpoint:
    """Validate a checkpoint's bytes; `sidecar(digest)` reads and validates its JSON."""
    header = _parse_header(path, blob)
    metadata = header.get("__metadata__")
    if not isinstance(metadata, dict):
        raise CheckpointError(f"{path}: no tyre_node metadata in the safetensors header")
    _check_metadata(path, metadata)
    hidden = _parse_hidden(path, metadata.get("hidden"))
    members = _parse_members(path, metadata.get("members"))
    unmeasured = _parse_unmeasured(path, metadata.get("unmeasured"))
    refit = _parse_refit(path, metadata.get("mf_refit"))
    refit_sigma = _parse_refit(path, metadata.get("refit_sigma"), "refit_sigma")
    if refit_sigma and (not refit or set(refit_sigma) & set(refit)):
        raise CheckpointError(f"{path}: invalid refit_sigma (names the refit held: it needs an mf_refit "
                              "and none of its names)")
    shrinkage = _parse_shrinkage(path, metadata.get("shrinkage"))
    refit_kappa, relaxation = (_parse_choice(path, key, metadata.get(key)) for key in ("refit_kappa", "relaxation"))
    relaxation_scale = _parse_relaxation_scale(path, metadata.get("relaxation_scale"))
    tensors = _load_tensors(path, blob)
    _check_tensors(path, tensors, hidden, members)
    digest = hashlib.sha256(blob).hexdigest()
    info = sidecar(digest)
    if info.get("unmeasured", []) != list(unmeasured):
        raise CheckpointError(f"{sidecar_path(path)}: its unmeasured channels differ from the weights' "
                              f"{list(unmeasured)}")
    if info.get("mf_refit", {}) != refit:
        raise CheckpointError(f"{sidecar_path(path)}: its mf_refit differs from the weights' {refit}")
    if tuple(info.get("shrinkage", [None] * len(OUTPUTS))) != shrinkage:
        raise CheckpointError(f"{sidecar_path(path)}: its shrinkage differs from the weights' {list(shrinkage)}")
    for key, value in (("refit_kappa", refit_kappa), ("relaxation", relaxation)):
        if info.get(key, CHOICES[key][0]) != value:
            raise CheckpointError(f"{sidecar_path(path)}: its {key} differs from the weights' {value!r}")
    if info.get("relaxation_scale", [1.0, 1.0]) != list(relaxation_scale):
        raise CheckpointError(f"{sidecar_path(path)}: its relaxation_scale differs from the weights' "
                              f"{list(relaxation_scale)}")
    if info.get("refit_sigma", {}) != refit_sigma:
        raise CheckpointError(f"{sidecar_path(path)}: its refit_sigma differs from the weights' {refit_sigma}")
    return Checkpoint(path, {k: v.astype(np.float64) for k, v in tensors.items()}, hidden, digest, info, unmeasured,
                      refit, shrinkage, refit_kappa, relaxation, relaxation_scale, refit_sigma)


# header entries that name one of a few choices; the first is what a checkpoint without the entry means
CHOICES: dict[str, tuple[str, ...]] = {"refit_kappa": ("kinematic", "relaxed"), "relaxation": RELAXATIONS}


def _parse_choice(path: Path, key: str, text: Any) -> str:
    """The header's `key` (CHOICES): one of its choices; absent = the first (what older checkpoints mean)."""
    if text is None:
        return CHOICES[key][0]
    if text not in CHOICES[key]:
        raise CheckpointError(f"{path}: invalid {key} (one of {list(CHOICES[key])})")
    return str(text)


def _parse_relaxation_scale(path: Path, text: Any) -> tuple[float, float]:
    """The header's `relaxation_scale`: [s_kappa, s_alpha] within RELAXATION_SCALE_RANGE; absent = [1, 1]."""
    if text is None:
        return (1.0, 1.0)
    values = _json(text)
    low, high = RELAXATION_SCALE_RANGE
    if (not isinstance(values, list) or len(values) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                       and low <= v <= high for v in values)):
        raise CheckpointError(f"{path}: invalid relaxation_scale (two factors [s_kappa, s_alpha] within "
                              f"{low:g}-{high:g})")
    return float(values[0]), float(values[1])


def _parse_shrinkage(path: Path, text: Any) -> tuple[float | None, ...]:
    """The header's `shrinkage`: per output a prior std >= 0 (N, N, N m), or null (not shrunk); absent = none."""
    if text is None:
        return (None,) * len(OUTPUTS)
    values = _json(text)
    if (not isinstance(values, list) or len(values) != len(OUTPUTS)
            or not all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                     and 0.0 <= v <= MAX_REFIT_MAGNITUDE) for v in values)):
        raise CheckpointError(f"{path}: invalid shrinkage (one prior std >= 0 or null per output {list(OUTPUTS)})")
    return tuple(None if v is None else float(v) for v in values)


def _parse_refit(path: Path, text: Any, key: str = "mf_refit") -> dict[str, float]:
    """The header's `mf_refit` (or `refit_sigma`) map: at most MAX_REFIT_NAMES parameter names (TNO
    spelling) to finite numbers; absent = none. Whether the tyre has those names is checked when the
    refit MF is built."""
    if text is None:
        return {}
    values = _json(text)
    if (not isinstance(values, dict) or len(values) > MAX_REFIT_NAMES
            or not all(isinstance(k, str) and _REFIT_NAME.fullmatch(k) for k in values)
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                       and abs(v) <= MAX_REFIT_MAGNITUDE for v in values.values())):
        raise CheckpointError(f"{path}: invalid {key} (a map of at most {MAX_REFIT_NAMES} upper-case "
                              f"parameter names to finite numbers within +-{MAX_REFIT_MAGNITUDE:g})")
    return {k: float(v) for k, v in values.items()}


def _parse_unmeasured(path: Path, text: Any) -> tuple[str, ...]:
    """The header's `unmeasured` list: distinct names of OUTPUTS, at least one output left; absent = none."""
    if text is None:
        return ()
    names = _json(text)
    if (not isinstance(names, list) or not all(isinstance(n, str) and n in OUTPUTS for n in names)
            or len(set(names)) != len(names) or len(names) >= len(OUTPUTS)):
        raise CheckpointError(f"{path}: invalid unmeasured channels (a list of at most "
                              f"{len(OUTPUTS) - 1} of {list(OUTPUTS)})")
    return tuple(ch for ch in OUTPUTS if ch in names)


def read_checkpoint_bytes(path: Path) -> bytes:
    """The bytes of a .safetensors file, read without blocking and within the size limit."""
    if path.suffix != ".safetensors":
        raise CheckpointError(f"{path}: not a .safetensors file (only safetensors checkpoints are loaded)")
    return _read_regular_file(path)


def _read_regular_file(path: Path) -> bytes:
    """At most MAX_CHECKPOINT_BYTES of a regular file, read without blocking (`tyre_node.files`)."""
    try:
        return read_regular_file(path, MAX_CHECKPOINT_BYTES)
    except FileRefused as err:
        raise CheckpointError(f"{path}: {err}") from None


def _parse_header(path: Path, blob: bytes) -> dict[str, Any]:
    """The safetensors header, recognised by its structure: a little-endian u64 length that fits
    the file, then that many bytes of a JSON object. Only a file that is not one is checked for
    pickle or zip magic: a header length whose low byte is 0x80 (e.g. the header of
    `--hidden 32,32,32,32`) starts the file like a pickle does."""
    header, problem = _safetensors_header(blob)
    if header is not None:
        return header
    if blob.startswith(_PICKLE_OR_ZIP):
        raise CheckpointError(f"{path}: this is a pickle or zip archive (e.g. torch.save output) renamed to "
                              ".safetensors; refused, it is never unpickled")
    raise CheckpointError(f"{path}: {problem}")


def _safetensors_header(blob: bytes) -> tuple[dict[str, Any] | None, str]:
    """(header, "") of a structurally valid safetensors file, else (None, what is wrong)."""
    if len(blob) < 8:
        return None, f"truncated ({len(blob)} bytes, no safetensors header)"
    (n,) = struct.unpack("<Q", blob[:8])
    if n < 2 or n > MAX_HEADER_BYTES or 8 + n > len(blob):
        return None, f"corrupt or truncated safetensors header (declares {n} bytes, file has {len(blob)})"
    try:
        header = json.loads(blob[8:8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        return None, f"corrupt safetensors header: {type(err).__name__} at byte {_error_position(err)}"
    except RecursionError:
        return None, "corrupt safetensors header: JSON nested too deeply"
    if not isinstance(header, dict):
        return None, "corrupt safetensors header (not a JSON object)"
    return header, ""


def _error_position(err: UnicodeDecodeError | json.JSONDecodeError) -> int:
    return err.start if isinstance(err, UnicodeDecodeError) else err.pos


def _check_metadata(path: Path, metadata: dict[str, Any]) -> None:
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: the format is not {FORMAT!r}")
    if metadata.get("architecture") != ARCHITECTURE:
        raise CheckpointError(f"{path}: the architecture is not {ARCHITECTURE!r}")
    for key, ours in (("features", FEATURES), ("outputs", OUTPUTS)):
        if _json(metadata.get(key)) != list(ours):
            raise CheckpointError(f"{path}: incompatible {key}: the checkpoint's differ from the ones "
                                  f"this tyre_node builds, {list(ours)}")


def _json(text: Any) -> Any:
    """A header entry parsed as JSON; None when it is absent, not text or not JSON."""
    try:
        return json.loads(text)
    except (TypeError, json.JSONDecodeError):
        return None


def _parse_hidden(path: Path, text: Any) -> tuple[int, ...]:
    hidden = _json(text)
    if (not isinstance(hidden, list) or not 1 <= len(hidden) <= MAX_HIDDEN_LAYERS
            or not all(isinstance(h, int) and 1 <= h <= MAX_HIDDEN_WIDTH for h in hidden)):
        raise CheckpointError(f"{path}: invalid hidden layer sizes (1..{MAX_HIDDEN_LAYERS} widths of "
                              f"1..{MAX_HIDDEN_WIDTH})")
    return tuple(hidden)


def _parse_members(path: Path, text: Any) -> int:
    members = _json(text)
    if not isinstance(members, int) or isinstance(members, bool) or not 1 <= members <= MAX_MEMBERS:
        raise CheckpointError(f"{path}: invalid ensemble size {text!r} (1..{MAX_MEMBERS} members)")
    return members


def _load_tensors(path: Path, blob: bytes) -> dict[str, np.ndarray]:
    from safetensors.numpy import load

    try:
        return load(blob)
    except Exception as err:  # noqa: BLE001 — safetensors raises several types for malformed files
        raise CheckpointError(f"{path}: corrupt safetensors data ({type(err).__name__})") from None


def _check_tensors(path: Path, tensors: dict[str, np.ndarray], hidden: tuple[int, ...], members: int) -> None:
    expected = {**mlp_shapes(hidden, members), **CONSTANT_TENSORS}
    if set(tensors) != set(expected):
        missing, extra = sorted(set(expected) - set(tensors)), sorted(set(tensors) - set(expected))
        raise CheckpointError(f"{path}: wrong tensors (missing {missing}, {len(extra)} unexpected)")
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
    calibration = tensors["calibration.std"]
    if np.any(calibration[:, 0] < 0) or np.any(calibration[:, 1] <= 0):
        raise CheckpointError(f"{path}: calibration.std needs spread scales >= 0 and floors > 0")


def _read_sidecar(path: Path, digest: str) -> dict[str, Any]:
    side = sidecar_path(path)
    try:
        blob = _read_regular_file(side)
    except CheckpointError as err:
        raise CheckpointError(f"{path}: its metadata {side.name} cannot be read: {err}") from None
    return _parse_sidecar(side, blob, digest, path)


def _parse_sidecar(side: Path, blob: bytes, digest: str, path: Path) -> dict[str, Any]:
    try:
        info = json.loads(blob.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise CheckpointError(f"{side}: metadata is not UTF-8 text (byte {err.start})") from None
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{side}: corrupt JSON metadata: {err}") from None
    except RecursionError:
        raise CheckpointError(f"{side}: corrupt JSON metadata: nested too deeply") from None
    if not isinstance(info, dict):
        raise CheckpointError(f"{side}: metadata is not a JSON object")
    if info.get("weights_sha256") != digest:
        raise CheckpointError(f"{path}: sha256 {digest[:12]}... does not match the weights_sha256 of "
                              f"{side.name}: weights modified or metadata stale")
    if info.get("features") != list(FEATURES):
        raise CheckpointError(f"{side}: its feature list differs from the weights', {list(FEATURES)}")
    return info
