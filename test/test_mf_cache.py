"""Where numba caches the compiled one-point Magic Formula (physics/mf/kernel.py): an install that
can write neither the package's __pycache__ nor the user's cache folder still imports, and caches in
a private per-user folder of the temporary directory."""
from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "tyre_node"

_PROBE = """
import numba, sys
import tyre_node.physics.mf.kernel as kernel
assert kernel.__file__.startswith(sys.argv[1]), kernel.__file__
print(numba.config.CACHE_DIR or "-")
print(kernel.point.stats.cache_path)
"""


def _probe(copy_root: Path, env_extra: dict[str, str]) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(copy_root), **env_extra)
    run = subprocess.run([sys.executable, "-c", _PROBE, str(copy_root)], env=env, capture_output=True,
                         text=True, timeout=60, cwd=copy_root)
    assert run.returncode == 0, run.stderr[-3000:]
    return run.stdout.split()


@pytest.fixture(scope="module")
def unwritable_install(tmp_path_factory) -> Path:
    """A copy of the package whose physics/mf/__pycache__ cannot be created (a file is in its
    place: the tests run as any user, root included, for whom permission bits do not stop a write)."""
    root = tmp_path_factory.mktemp("install")
    shutil.copytree(PACKAGE, root / "tyre_node", ignore=shutil.ignore_patterns("__pycache__"))
    (root / "tyre_node" / "physics" / "mf" / "__pycache__").write_text("not a folder\n")
    return root


def test_no_writable_cache_folder_falls_back_to_a_private_one(unwritable_install, tmp_path):
    no_home = str(tmp_path / "a_file")
    Path(no_home).write_text("")  # XDG_CACHE_HOME under a file: the user-wide cache cannot exist either
    cache_dir, cache_path = _probe(unwritable_install, {"XDG_CACHE_HOME": no_home + "/cache",
                                                        "HOME": no_home + "/home"})
    folder = Path(cache_dir)
    assert folder.name.startswith("tyre_node-numba-") and cache_path.startswith(cache_dir)
    st = folder.lstat()
    assert stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o077


def test_a_writable_user_cache_is_numbas_own_choice(unwritable_install, tmp_path):
    cache_dir, cache_path = _probe(unwritable_install, {"XDG_CACHE_HOME": str(tmp_path / "cache")})
    assert cache_dir == "-" and cache_path.startswith(str(tmp_path / "cache" / "numba"))


def test_a_fallback_folder_someone_else_could_write_is_not_used(monkeypatch, tmp_path):
    from tyre_node.physics.mf import kernel
    monkeypatch.setattr(kernel.tempfile, "gettempdir", lambda: str(tmp_path))
    shared = tmp_path / f"tyre_node-numba-{os.getuid()}"
    shared.mkdir()
    shared.chmod(0o777)  # planted by another user, or opened up: its pickles are not to be loaded
    chosen = kernel.fallback_cache_dir()
    assert chosen != shared and not chosen.stat().st_mode & 0o077
