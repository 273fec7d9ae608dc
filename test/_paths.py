"""Where the tests find the repository and its test data (all inside the repository).

The oracles travel with the clone (`test/data/README.md` lists them and their sources): a user's
`git clone` alone runs every test. The .tir files live once, in `config/tyres/`, where the node uses them.

`data_files` is how a test takes a data set: it fails at collection when the set is not exactly the
expected one, so a missing oracle is an error, never an empty parametrisation that skips.
"""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "test" / "data"
TYRES = REPO / "config" / "tyres"
MFEVAL = DATA / "mfeval"
BAGS = DATA / "bags"


class MissingTestData(RuntimeError):
    """A data set the tests need is absent or incomplete."""


def data_files(folder: Path, pattern: str, expected: int) -> list[Path]:
    """The files in `folder` matching `pattern`, sorted; raises unless there are exactly `expected`."""
    found = sorted(folder.glob(pattern))
    if len(found) != expected:
        raise MissingTestData(f"expected {expected} files {pattern!r} in {folder}, found {len(found)}: "
                              f"{[p.name for p in found]}")
    return found
