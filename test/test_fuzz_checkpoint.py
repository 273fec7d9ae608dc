"""Mutated fusion checkpoints: every damaged or foreign file is refused with a `CheckpointError`
that names the file -- never another exception, never a hang, and never an unpickling.

A valid checkpoint is written with `save_checkpoint` (random weights), then mutated: truncated at
many offsets, byte flips anywhere, a corrupt header (length field, JSON, offsets, dtypes, shapes),
wrong tensor shapes / names / values with a *consistent* sidecar (so the deep checks are reached,
not only the hash check), a wrong or reordered feature list, bad metadata, a damaged or missing
JSON sidecar, and foreign files renamed to .safetensors: a real pickle (made with pickle.dumps of a
harmless object whose unpickling would set a flag), a torch.save zip, and a FIFO. Both
`load_checkpoint` and the node's entry point `load_fusion` are exercised.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import pickle  # noqa: TID251 — writes hostile pickles to prove the loader refuses them
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tyre_node.fusion.checkpoint import (
    ARCHITECTURE,
    CONSTANT_TENSORS,
    FORMAT,
    CheckpointError,
    load_checkpoint,
    mlp_shapes,
    save_checkpoint,
    sidecar_path,
)
from tyre_node.fusion.features import FEATURES, OUTPUTS
from tyre_node.fusion.inference import load_fusion

HIDDEN = (16, 16)
MEMBERS = 3
UNPICKLED: list[str] = []


def mark_unpickled() -> None:
    UNPICKLED.append("unpickled!")


class Sentinel:
    """Harmless: unpickling it only calls mark_unpickled, and the tests check UNPICKLED stays empty."""

    def __reduce__(self):
        return (mark_unpickled, ())


def valid_tensors(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    tensors = {k: rng.normal(0, 0.3, s).astype(np.float32) for k, s in mlp_shapes(HIDDEN, MEMBERS).items()}
    tensors.update({"norm.center": rng.normal(0, 0.1, len(FEATURES)),
                    "norm.scale": rng.uniform(0.5, 2.0, len(FEATURES)),
                    "tyre.constants": np.array([4000.0, 0.3135, 2.2e5]), "guard.bounds": np.array([1.3, 0.08]),
                    "calibration.std": np.tile([1.5, 20.0], (6, 1))})
    assert set(tensors) == set(mlp_shapes(HIDDEN, MEMBERS)) | set(CONSTANT_TENSORS)
    return tensors


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ckpt") / "good.safetensors"
    save_checkpoint(path, valid_tensors(), HIDDEN, {"seed": 0})
    return path


def _split(blob: bytes) -> tuple[dict, bytes]:
    (n,) = struct.unpack("<Q", blob[:8])
    return json.loads(blob[8:8 + n]), blob[8 + n:]


def _join(header: dict, data: bytes) -> bytes:
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + data


def write_pair(folder: Path, name: str, blob: bytes, sidecar: dict | None, consistent: bool = True) -> Path:
    """NAME.safetensors + NAME.json; `consistent` makes the sidecar's hash match the blob."""
    path = folder / f"{name}.safetensors"
    path.write_bytes(blob)
    if sidecar is not None:
        side = dict(sidecar)
        if consistent:
            side["weights_sha256"] = hashlib.sha256(blob).hexdigest()
        sidecar_path(path).write_text(json.dumps(side))
    return path


def assert_refused(path: Path, *, names: str | None = None) -> str:
    """Both loaders refuse `path` with a CheckpointError naming the file; returns the message."""
    messages = []
    for loader in (load_checkpoint, load_fusion):
        try:
            loader(path)
        except CheckpointError as exc:
            messages.append(str(exc))
        except BaseException as exc:
            raise AssertionError(f"{path.name}: {loader.__name__} raised {type(exc).__name__}: {exc}") from exc
        else:
            raise AssertionError(f"{path.name}: {loader.__name__} accepted a damaged checkpoint")
    msg = messages[0]
    assert path.name in msg or sidecar_path(path).name in msg, msg
    if names is not None:
        assert names in msg, msg
    assert not UNPICKLED
    return msg


def test_the_valid_checkpoint_loads(good):
    fusion = load_fusion(good)
    assert fusion.sha256 == hashlib.sha256(good.read_bytes()).hexdigest()
    ckpt = load_checkpoint(good)
    assert ckpt.hidden == HIDDEN and set(ckpt.tensors) == set(mlp_shapes(HIDDEN, MEMBERS)) | set(CONSTANT_TENSORS)


def test_truncated_at_every_offset_class(good, tmp_path):
    blob = good.read_bytes()
    side = json.loads(sidecar_path(good).read_text())
    header_end = 8 + struct.unpack("<Q", blob[:8])[0]
    cuts = sorted({0, 1, 7, 8, 9, header_end - 1, header_end, header_end + 1, len(blob) - 1,
                   *np.linspace(0, len(blob) - 1, 60).astype(int).tolist()})
    for cut in cuts:
        # with a consistent sidecar the truncation itself must be detected, not only the hash
        assert_refused(write_pair(tmp_path, f"cut{cut}", blob[:cut], side, consistent=True))
        assert_refused(write_pair(tmp_path, f"cutstale{cut}", blob[:cut], side, consistent=False))


def test_any_byte_flip_is_refused(good, tmp_path):
    blob = good.read_bytes()
    side = json.loads(sidecar_path(good).read_text())
    rng = np.random.default_rng(1)
    for k, pos in enumerate(rng.integers(0, len(blob), 150)):
        flipped = bytearray(blob)
        flipped[pos] ^= int(rng.integers(1, 256))
        assert_refused(write_pair(tmp_path, f"flip{k}", bytes(flipped), side, consistent=False))


def _header_cases(blob: bytes) -> list[tuple[str, bytes, str | None]]:
    header, data = _split(blob)
    first = next(k for k in header if k.startswith("mlp."))
    cases = []

    def edit(name: str, fn, expect: str | None = None) -> None:
        h = json.loads(json.dumps(header))
        fn(h)
        cases.append((name, _join(h, data), expect))

    n = struct.unpack("<Q", blob[:8])[0]
    cases += [("length-huge", struct.pack("<Q", 2**63) + blob[8:], "header"),
              ("length-zero", struct.pack("<Q", 0) + blob[8:], "header"),
              ("length-short", struct.pack("<Q", n - 5) + blob[8:], None),
              ("length-long", struct.pack("<Q", n + 3) + blob[8:], None),
              ("json-garbage", struct.pack("<Q", 16) + b"{not json at all" + data, "header"),
              ("json-array", _join_raw(b"[1, 2, 3]", data), "header"),
              ("json-non-utf8", _join_raw(b'{"\xff\xfe": 1}', data), "header"),
              ("no-metadata", _join({k: v for k, v in header.items() if k != "__metadata__"}, data), "metadata")]
    edit("offsets-beyond-file", lambda h: h[first].__setitem__("data_offsets", [0, 10**12]))
    edit("offsets-reversed", lambda h: h[first].__setitem__("data_offsets", h[first]["data_offsets"][::-1]))
    edit("offsets-negative", lambda h: h[first].__setitem__("data_offsets", [-8, 0]))
    edit("offsets-overlap", lambda h: h[first].__setitem__("data_offsets", [0, 64]))
    edit("dtype-int64", lambda h: h[first].__setitem__("dtype", "I64"))
    edit("dtype-bogus", lambda h: h[first].__setitem__("dtype", "Q99"))
    edit("dtype-bool", lambda h: h[first].__setitem__("dtype", "BOOL"))
    edit("shape-inconsistent", lambda h: h[first].__setitem__("shape", [3, 3]))
    edit("shape-negative", lambda h: h[first].__setitem__("shape", [-1, 16]))
    edit("shape-huge", lambda h: h[first].__setitem__("shape", [2**40, 2**40]))
    edit("tensor-not-object", lambda h: h.__setitem__(first, "weights"))
    edit("format-wrong", lambda h: h["__metadata__"].__setitem__("format", "other/1"), "format")
    edit("architecture-wrong", lambda h: h["__metadata__"].__setitem__("architecture", "resnet"), "architecture")
    edit("features-dropped", lambda h: h["__metadata__"].__setitem__("features", json.dumps(list(FEATURES[:-1]))),
         "features")
    edit("features-reordered", lambda h: h["__metadata__"].__setitem__(
        "features", json.dumps(list(FEATURES[1:]) + [FEATURES[0]])), "features")
    edit("features-renamed", lambda h: h["__metadata__"].__setitem__(
        "features", json.dumps(["x_" + f for f in FEATURES])), "features")
    edit("features-not-json", lambda h: h["__metadata__"].__setitem__("features", "[kappa, alpha"), "features")
    edit("outputs-wrong", lambda h: h["__metadata__"].__setitem__("outputs", json.dumps(["Fx", "Fy"])), "outputs")
    for bad in ("[0]", "[-16]", "[100000]", '"16"', "[16.5]", "[]", json.dumps([4] * 9), "{}", "null", "[true]"):
        edit(f"hidden-{bad[:10]}", lambda h, b=bad: h["__metadata__"].__setitem__("hidden", b), "hidden")
    edit("hidden-consistent-but-wrong", lambda h: h["__metadata__"].__setitem__("hidden", "[8]"))
    for bad in ("0", "-1", "65", '"3"', "3.0", "true", "null", "[3]"):
        edit(f"members-{bad}", lambda h, b=bad: h["__metadata__"].__setitem__("members", b), "ensemble")
    edit("members-consistent-but-wrong", lambda h: h["__metadata__"].__setitem__("members", "2"))
    return cases


def _join_raw(text: bytes, data: bytes) -> bytes:
    return struct.pack("<Q", len(text)) + text + data


def test_corrupt_headers_are_refused(good, tmp_path):
    side = json.loads(sidecar_path(good).read_text())
    cases = _header_cases(good.read_bytes())
    assert len(cases) >= 35
    for name, blob, expect in cases:
        assert_refused(write_pair(tmp_path, name, blob, side), names=expect)


def _with_tensors(tensors: dict[str, np.ndarray], hidden=HIDDEN, metadata: dict | None = None) -> bytes:
    from safetensors.numpy import save

    meta = {"format": FORMAT, "architecture": ARCHITECTURE,
            "features": json.dumps(list(FEATURES)), "outputs": json.dumps(list(OUTPUTS)),
            "hidden": json.dumps(list(hidden)), "members": json.dumps(MEMBERS), **(metadata or {})}
    return save({k: np.ascontiguousarray(v) for k, v in tensors.items()}, metadata=meta)


def test_wrong_shapes_names_and_values_are_refused(good, tmp_path):
    """Self-consistent files (valid safetensors, matching sidecar) whose content is wrong."""
    side = json.loads(sidecar_path(good).read_text())
    t = valid_tensors()
    w0 = next(k for k in t if k.endswith("weight"))
    cases = {
        "weight-transposed": ({**t, w0: np.ascontiguousarray(t[w0].T)}, "shape"),
        "weight-one-feature-short": ({**t, w0: t[w0][:, :-1].copy()}, "shape"),
        "bias-too-long": ({**t, "mlp.0.bias": np.zeros(17, np.float32)}, "shape"),
        "scale-wrong-length": ({**t, "norm.scale": np.ones(len(FEATURES) + 1)}, "shape"),
        "tensor-missing": ({k: v for k, v in t.items() if k != "guard.bounds"}, "missing"),
        "tensor-extra": ({**t, "mlp.99.weight": np.zeros((2, 2), np.float32)}, "unexpected"),
        "int-weights": ({**t, w0: t[w0].astype(np.int32)}, "dtype"),
        "float16-weights": ({**t, w0: t[w0].astype(np.float16)}, "dtype"),
        "nan-weight": ({**t, w0: np.where(np.arange(t[w0].size).reshape(t[w0].shape) == 3, np.nan, t[w0])
                        .astype(np.float32)}, "NaN"),
        "inf-center": ({**t, "norm.center": np.full(len(FEATURES), np.inf)}, "NaN"),
        "zero-scale": ({**t, "norm.scale": np.zeros(len(FEATURES))}, "> 0"),
        "negative-bounds": ({**t, "guard.bounds": np.array([-1.0, 0.08])}, "> 0"),
        "zero-constants": ({**t, "tyre.constants": np.zeros(3)}, "> 0"),
        "scalar-bounds": ({**t, "guard.bounds": np.array(1.3)}, "shape"),
        "negative-spread-scale": ({**t, "calibration.std": np.tile([-1.0, 20.0], (6, 1))}, "calibration"),
        "zero-std-floor": ({**t, "calibration.std": np.tile([1.0, 0.0], (6, 1))}, "calibration"),
        "calibration-missing": ({k: v for k, v in t.items() if k != "calibration.std"}, "missing"),
        "one-member-short": ({**t, w0: t[w0][:-1].copy()}, "shape"),
        "asym-head-wrong-width": ({**t, "asym.weight": np.zeros((MEMBERS, 6, HIDDEN[-1] + 1), np.float32)}, "shape"),
    }
    for name, (tensors, expect) in cases.items():
        assert_refused(write_pair(tmp_path, name, _with_tensors(tensors), side), names=expect)
    # hidden sizes that match the metadata but not the feature count the code builds
    bad_hidden = {k: v for k, v in t.items() if not k.startswith("mlp.")}
    bad_hidden = {k: v for k, v in bad_hidden.items() if not k.startswith("asym.")}
    bad_hidden.update({k: np.zeros(s, np.float32) for k, s in mlp_shapes((8,), MEMBERS).items()})
    bad_hidden["mlp.0.weight"] = np.zeros((MEMBERS, 8, len(FEATURES) - 2), np.float32)
    assert_refused(write_pair(tmp_path, "first-layer-wrong-width", _with_tensors(bad_hidden, (8,)), side),
                   names="shape")


def test_sidecar_faults_are_refused(good, tmp_path):
    blob = good.read_bytes()
    side = json.loads(sidecar_path(good).read_text())
    assert_refused(write_pair(tmp_path, "no-sidecar", blob, None), names="metadata")
    assert_refused(write_pair(tmp_path, "stale-hash", blob, {**side, "weights_sha256": "0" * 64},
                              consistent=False), names="sha256")
    assert_refused(write_pair(tmp_path, "sidecar-features", blob, {**side, "features": list(FEATURES[::-1])}),
                   names="feature")
    for name, text in (("sidecar-garbage", b"{oops"), ("sidecar-array", b"[1, 2]"), ("sidecar-empty", b""),
                       ("sidecar-null", b"null")):
        path = write_pair(tmp_path, name, blob, None)
        sidecar_path(path).write_bytes(text)
        assert_refused(path)
    path = write_pair(tmp_path, "sidecar-dir", blob, None)
    sidecar_path(path).mkdir()
    assert_refused(path)


def test_non_utf8_sidecar_is_refused(good, tmp_path):
    path = write_pair(tmp_path, "sidecar-latin1", good.read_bytes(), None)
    sidecar_path(path).write_bytes(b'{"features": "\xff\xfe"}')
    assert_refused(path)


@pytest.mark.parametrize("where", ["header", "sidecar"])
def test_deeply_nested_json_is_refused(good, tmp_path, where):
    deep = b"[" * 100000 + b"]" * 100000
    blob = good.read_bytes()
    side = json.loads(sidecar_path(good).read_text())
    if where == "header":
        _, data = _split(blob)
        assert_refused(write_pair(tmp_path, "deep", _join_raw(deep, data), side))
    else:
        path = write_pair(tmp_path, "deep", blob, None)
        sidecar_path(path).write_bytes(deep)
        assert_refused(path)


def test_foreign_files_renamed_to_safetensors_are_never_unpickled(good, tmp_path, monkeypatch):
    side = json.loads(sidecar_path(good).read_text())

    def forbidden(*args, **kwargs):
        UNPICKLED.append("pickle API called")
        raise AssertionError("a checkpoint loader called the pickle API")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, forbidden)
    payload = {"weights": [1.0, 2.0], "sentinel": Sentinel()}
    pickles = {f"pickle-protocol-{p}": pickle.dumps(payload, protocol=p) for p in range(0, pickle.HIGHEST_PROTOCOL + 1)}
    import torch
    buffer = io.BytesIO()
    torch.save({"mlp.0.weight": torch.zeros(2, 2)}, buffer)
    foreign = {**pickles, "torch-save-zip": buffer.getvalue(),
               "pickle-after-fake-length": struct.pack("<Q", 20) + pickles["pickle-protocol-4"]}
    for name, blob in foreign.items():
        msg = assert_refused(write_pair(tmp_path, name, blob, side))
        if blob[:1] == b"\x80" or blob[:2] == b"PK":
            assert "pickle" in msg and "never unpickled" in msg, msg
    assert not UNPICKLED
    # the sentinel does work: a real unpickling would have been noticed
    monkeypatch.undo()
    pickle.loads(pickles["pickle-protocol-2"])  # noqa: S301 — our own sentinel payload, built just above
    assert UNPICKLED == ["unpickled!"]
    UNPICKLED.clear()


def test_paths_that_are_not_checkpoints(good, tmp_path):
    assert_refused(tmp_path / "missing.safetensors")
    (tmp_path / "folder.safetensors").mkdir()
    assert_refused(tmp_path / "folder.safetensors")
    renamed = tmp_path / "good.pt"
    renamed.write_bytes(good.read_bytes())
    with pytest.raises(CheckpointError, match="safetensors"):
        load_checkpoint(renamed)
    big = tmp_path / "big.safetensors"
    with open(big, "wb") as f:
        f.truncate(65 * 1024 * 1024)  # sparse: over the 64 MiB limit without using the disk
    assert "limit" in assert_refused(big)


def test_a_fifo_named_safetensors_is_refused_at_once(tmp_path):
    fifo = tmp_path / "fifo.safetensors"
    os.mkfifo(fifo)
    code = textwrap.dedent(f"""
        from tyre_node.fusion.checkpoint import CheckpointError, load_checkpoint
        try:
            load_checkpoint({str(fifo)!r})
        except CheckpointError as exc:
            print("refused:", exc)
    """)
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=8)
    except subprocess.TimeoutExpired:
        pytest.fail("load_checkpoint blocked on a FIFO for 8 s")
    assert out.stdout.startswith("refused:"), out.stdout + out.stderr


# ------------------------------------------------------------------ safetensors recognised by structure
def _tensors_for(hidden: tuple[int, ...]) -> dict[str, np.ndarray]:
    # one member: `tyre train` refuses a --hidden x --members whose checkpoint would exceed the size limit
    tensors = {k: np.full(s, 0.01, np.float32) for k, s in mlp_shapes(hidden, 1).items()}
    tensors.update({"norm.center": np.zeros(len(FEATURES)), "norm.scale": np.ones(len(FEATURES)),
                    "tyre.constants": np.array([4000.0, 0.3135, 2.2e5]), "guard.bounds": np.array([1.3, 0.08]),
                    "calibration.std": np.tile([1.0, 10.0], (6, 1))})
    return tensors


def _header_length(path: Path) -> int:
    with open(path, "rb") as f:
        return struct.unpack("<Q", f.read(8))[0]


def _trainable_hidden_sizes() -> list[tuple[int, ...]]:
    """Every size `tyre train --hidden` accepts up to a bound: every width 1..256 with one layer,
    every pair of widths 1..24, equal widths 1..48 for 3..8 layers, and the issue's examples."""
    from tyre_node.cli.train import MAX_TRAIN_WIDTH, _hidden
    from tyre_node.fusion.checkpoint import MAX_HIDDEN_LAYERS

    sizes = {(w,) for w in range(1, 257)}
    sizes |= {(a, b) for a in range(1, 25) for b in range(1, 25)}
    sizes |= {(w,) * n for n in range(3, MAX_HIDDEN_LAYERS + 1) for w in range(1, 49)}
    sizes |= {(32,) * 4, (64,) * 4, (MAX_TRAIN_WIDTH,) * 2, (MAX_TRAIN_WIDTH,) * MAX_HIDDEN_LAYERS}
    for hidden in sizes:  # each is one the CLI accepts
        assert _hidden(",".join(map(str, hidden))) == hidden
    return sorted(sizes, key=lambda h: (len(h), h))


def test_every_hidden_size_tyre_train_accepts_saves_and_loads(tmp_path):
    """Issue 14 defect 4: a header length with low byte 0x80 (--hidden 32,32,32,32, 64,64,64,64 and
    many more) was refused as a pickle when `tyre train` saved its result."""
    path = tmp_path / "h.safetensors"
    low_bytes = set()
    for hidden in _trainable_hidden_sizes():
        try:
            loaded = save_checkpoint(path, _tensors_for(hidden), hidden, {"seed": 0})
        except CheckpointError as exc:
            raise AssertionError(f"--hidden {','.join(map(str, hidden))}: {exc}") from None
        assert loaded.hidden == hidden
        low_bytes.add(_header_length(path) & 0xFF)
    # The colliding case must be among the saves whatever else the header holds: the example
    # size with a header grown a byte at a time (the refit map's names, which the header carries) walks
    # its length, padded to 8 by safetensors, over every multiple of 8 in 300 bytes, 0x80 included.
    for n, k in ((n, k) for n in range(28) for k in range(38)):
        if 0x80 in low_bytes:
            break
        refit = {**{f"N{i}": 1.0 for i in range(n)}, "M" + "X" * k: 1.0}
        loaded = save_checkpoint(path, _tensors_for((32,) * 4), (32,) * 4, {"seed": 0}, refit=refit)
        assert loaded.hidden == (32,) * 4
        low_bytes.add(_header_length(path) & 0xFF)
    assert 0x80 in low_bytes


@pytest.mark.parametrize("low_byte", range(256))
def test_a_header_length_ending_in_any_byte_loads(good, tmp_path, low_byte):
    """The same checkpoint with its JSON header padded (spaces, as safetensors pads) to a length
    ending in each byte value: all are the same valid safetensors file."""
    header, data = _split(good.read_bytes())
    text = json.dumps(header).encode()
    target = len(text) + (low_byte - len(text)) % 256
    blob = struct.pack("<Q", target) + text + b" " * (target - len(text)) + data
    assert blob[0] == low_byte
    path = write_pair(tmp_path, f"len{low_byte}", blob, json.loads(sidecar_path(good).read_text()))
    assert load_checkpoint(path).hidden == HIDDEN
    assert load_fusion(path).sha256 == hashlib.sha256(blob).hexdigest()
