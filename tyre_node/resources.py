"""Where the package's data (config/, msg_defs/) lives, from a source tree or an installed share.

Search order for the package share:
1. the source tree this module sits in (a checkout or an editable install: the folder holding
   ``package.xml`` and ``config/`` next to ``tyre_node/``), so edits are seen at once;
2. ``<prefix>/share/tyre_node`` for every prefix in ``AMENT_PREFIX_PATH`` (a colcon / ROS
   install), then ``sys.prefix`` (a pip install puts setup.py's data_files there).

Pure standard library: importable from every layer.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "tyre_node"
DEFAULT_TIR = "PacejkaBook_Defaults.tir"


class ResourceNotFound(FileNotFoundError):
    """A resource (or the package share itself) was not found; the message lists where we looked."""


def _is_share(folder: Path) -> bool:
    return (folder / "package.xml").is_file() and (folder / "config").is_dir()


def install_prefixes() -> list[Path]:
    """Where installed packages live, in search order: AMENT_PREFIX_PATH's prefixes, then sys.prefix."""
    return [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [Path(sys.prefix)]


def _share_candidates() -> list[Path]:
    return [Path(__file__).resolve().parent.parent, *(p / "share" / PACKAGE for p in install_prefixes())]


def package_share() -> Path:
    """The folder holding package.xml, config/ and msg_defs/ (source tree first, then installs)."""
    candidates = _share_candidates()
    for folder in candidates:
        if _is_share(folder):
            return folder
    looked = "\n  ".join(str(c) for c in candidates)
    raise ResourceNotFound(f"cannot find the {PACKAGE} share (package.xml + config/); looked in:\n  {looked}")


def default_tir_path() -> Path:
    """The project's default tyre, PacejkaBook_Defaults.tir (205/60R15, FNOMIN 4000 N), in the share.
    (A model file a profile or parameter names is found by `core.params.resolve_model_path`.)"""
    path = package_share() / "config" / "tyres" / DEFAULT_TIR
    if not path.is_file():
        raise ResourceNotFound(f"{path} does not exist")
    return path.resolve()
