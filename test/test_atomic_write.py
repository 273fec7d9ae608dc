"""`files.write_atomic`, the one atomic write: the three files it writes keep the modes they had
before it was shared (metadata.yaml and checkpoints as `open` makes them, the fitted .tir 0600 as
`tempfile.mkstemp` made it), it replaces a file whole, and it leaves no temporary behind."""
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from tyre_node.bag import metadata_yaml
from tyre_node.files import write_atomic
from tyre_node.fit.tirwrite import write_fitted
from tyre_node.fusion.checkpoint import write_checkpoint
from tyre_node.physics.tir import read_tir

BOOK = Path(__file__).resolve().parents[1] / "config" / "tyres" / "PacejkaBook_Defaults.tir"


@pytest.fixture
def umask():
    old = os.umask(0o027)  # not the usual 022: the default mode must follow the umask, as open's does
    yield 0o027
    os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_replaces_whole_and_leaves_no_temporary(tmp_path, umask):
    target = tmp_path / "f.bin"
    target.write_bytes(b"old content, longer than the new")
    assert write_atomic(target, b"new") == target
    assert target.read_bytes() == b"new" and _mode(target) == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]
    with pytest.raises(FileNotFoundError):
        write_atomic(tmp_path / "no such folder" / "f.bin", b"x")
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def test_each_writer_keeps_its_mode(tmp_path, umask):
    metadata_yaml.write(tmp_path, metadata_yaml.BagMetadata([], [], {}))
    assert _mode(tmp_path / "metadata.yaml") == 0o666 & ~umask
    assert metadata_yaml.read(tmp_path)["version"] == metadata_yaml.VERSION
    checkpoint = tmp_path / "ck.safetensors"
    write_checkpoint(checkpoint, b"blob", b"{}")
    assert _mode(checkpoint) == 0o666 & ~umask and checkpoint.read_bytes() == b"blob"
    assert _mode(checkpoint.with_suffix(".json")) == 0o666 & ~umask
    fitted = tmp_path / "fitted.tir"
    written = write_fitted(fitted, BOOK, {"LMUX": 1.1}, read_tir(BOOK), ["h"])
    assert _mode(fitted) == 0o600 and written["LMUX"] == 1.1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.json", "ck.safetensors", "fitted.tir",
                                                          "metadata.yaml"]
    assert np.isclose(read_tir(fitted)["LMUX"], 1.1)


def test_the_rename_is_flushed_with_a_folder_fsync_after_it(tmp_path, monkeypatch):
    """The rename lives in the folder's entry: write_atomic fsyncs the file, renames, then fsyncs the
    folder (files.py). The real calls run; the wrappers only record what they were given, in order."""
    import tyre_node.files as files

    calls: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        calls.append("fsync folder" if stat.S_ISDIR(os.fstat(fd).st_mode) else "fsync file")
        real_fsync(fd)

    def replace(src, dst) -> None:
        calls.append("rename")
        real_replace(src, dst)

    monkeypatch.setattr(files.os, "fsync", fsync)
    monkeypatch.setattr(files.os, "replace", replace)
    write_atomic(tmp_path / "f.bin", b"new")
    assert calls == ["fsync file", "rename", "fsync folder"]
    assert (tmp_path / "f.bin").read_bytes() == b"new"
