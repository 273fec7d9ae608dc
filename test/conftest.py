"""Fixtures shared by several test files; `tools/` on sys.path for the test tooling (`testing`)."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

_TOOLS = str(Path(__file__).resolve().parents[1] / "tools")
if _TOOLS not in sys.path:
    sys.path.insert(0, _TOOLS)  # test tooling lives in tools/testing/, outside the product


def pytest_sessionstart(session):
    """Compile the Magic Formula's numba point path once, into its on-disk cache, before any test
    starts a node or a CLI in a child process: on a fresh clone the first compile takes 10-30 s,
    which a child's start-up timeout should not have to absorb (later loads take ~0.5 s)."""
    from tyre_node.physics.mf import MagicFormula
    from tyre_node.physics.tir import read_tir
    from tyre_node.resources import default_tir_path
    MagicFormula(read_tir(default_tir_path()), 111).warm_up()


@pytest.fixture
def small_tmpfs(tmp_path):
    """A real 2 MiB file system (needs root), unmounted afterwards."""
    mount = tmp_path / "tmpfs"
    mount.mkdir()
    if os.geteuid() != 0:
        pytest.skip("the disk-full test needs root to mount a 2 MiB tmpfs")
    out = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], capture_output=True,
                         text=True)
    if out.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {out.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)
