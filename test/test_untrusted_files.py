"""Special files behind model paths (issue 14, defect 2): every reader of a model file refuses a
FIFO, a device, a folder, a socket, a symlink swapped to a FIFO after the path was checked, and a
file above its size cap, at once and with a reason, and never blocks.

The readers run in a child process with a timeout, because a blocking `open` of a FIFO cannot be
interrupted from inside the process that makes it: the test fails by timing out instead of hanging.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tyre_node.files import FileRefused, read_regular_file

KINDS = ("fifo", "dev_zero", "folder", "socket", "symlink_swapped_to_fifo", "huge", "missing")
READERS = ("read_tir", "load_checkpoint", "read_regular_file")
SUFFIX = {"read_tir": ".tir", "load_checkpoint": ".safetensors", "read_regular_file": ".bin"}

CHILD = textwrap.dedent("""
    import json, sys
    from tyre_node.files import FileRefused, read_regular_file
    from tyre_node.fusion.checkpoint import CheckpointError, load_checkpoint
    from tyre_node.physics.tir import TirError, read_tir
    readers = {"read_tir": read_tir, "load_checkpoint": load_checkpoint,
               "read_regular_file": lambda p: read_regular_file(p, 1 << 20)}
    results = {}
    for reader, path in json.loads(sys.argv[1]):
        try:
            readers[reader](path)
            results[f"{reader} {path}"] = "accepted"
        except (FileRefused, CheckpointError, TirError) as exc:
            results[f"{reader} {path}"] = "refused: " + str(exc)
        except BaseException as exc:
            results[f"{reader} {path}"] = f"raised {type(exc).__name__}: {exc}"
        print(json.dumps({f"{reader} {path}": results[f"{reader} {path}"]}), flush=True)
""")


def _make(kind: str, folder: Path, suffix: str, keep: list) -> Path:
    path = folder / f"{kind}{suffix}"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev_zero":
        path.symlink_to("/dev/zero")
    elif kind == "folder":
        path.mkdir()
    elif kind == "socket":
        server = socket.socket(socket.AF_UNIX)
        server.bind(str(path))
        keep.append(server)
    elif kind == "symlink_swapped_to_fifo":
        regular = folder / f"regular{suffix}"
        regular.write_bytes(b"[MODEL]\n")
        path.symlink_to(regular)
        assert path.is_file()  # what a path check sees; then the link is swapped under it
        fifo = folder / f"swapped{suffix}.fifo"
        os.mkfifo(fifo)
        path.unlink()
        path.symlink_to(fifo)
    elif kind == "huge":
        with open(path, "wb") as stream:
            stream.truncate(65 * 1024 * 1024)  # sparse: above every cap without using the disk
    return path


def test_every_reader_refuses_every_special_file_at_once(tmp_path):
    keep: list = []
    cases = []
    for reader in READERS:
        folder = tmp_path / reader
        folder.mkdir()
        cases += [(reader, str(_make(kind, folder, SUFFIX[reader], keep))) for kind in KINDS]
    try:
        out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(cases)], capture_output=True, text=True,
                             timeout=30)
    except subprocess.TimeoutExpired as exc:
        done = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        pytest.fail(f"a reader blocked; finished before it:\n{done}")
    finally:
        for s in keep:
            s.close()
    results = {k: v for line in out.stdout.splitlines() for k, v in json.loads(line).items()}
    assert len(results) == len(cases), out.stderr
    for key, result in results.items():
        assert result.startswith("refused: "), (key, result)
        reader, path = key.split(" ", 1)
        if reader != "read_regular_file":  # it leaves naming the file to its callers
            assert path in result, (key, result)
    kinds = {k.split(" ", 1)[1].rsplit("/", 1)[1]: v for k, v in results.items() if k.startswith("read_regular_file")}
    assert "a FIFO" in kinds["fifo.bin"] and "a FIFO" in kinds["symlink_swapped_to_fifo.bin"]
    assert "a character device" in kinds["dev_zero.bin"] and "a folder" in kinds["folder.bin"]
    assert "byte limit" in kinds["huge.bin"]  # a socket cannot even be opened (ENXIO)


def test_a_regular_file_is_read_whole_up_to_the_cap(tmp_path):
    path = tmp_path / "f.bin"
    for size in (0, 1, 4095, 1 << 16):
        path.write_bytes(os.urandom(size))
        assert read_regular_file(path, 1 << 16) == path.read_bytes()
    path.write_bytes(b"x" * ((1 << 16) + 1))
    with pytest.raises(FileRefused, match="byte limit"):
        read_regular_file(path, 1 << 16)
    with pytest.raises(FileRefused, match="cannot read"):
        read_regular_file(str(tmp_path / "bad\0name"), 10)
    with pytest.raises(FileRefused, match="cannot read"):
        read_regular_file(tmp_path / ("x" * 300), 10)  # ENAMETOOLONG
