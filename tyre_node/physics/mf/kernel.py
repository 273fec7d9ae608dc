"""The one-wheel hot path: the Magic Formula equation functions compiled by numba, unchanged.

`solver.solve` and every function it calls are plain python written against `_xp` (numpy names), so
they run on arrays as they are (the batch path). For one operating point they are compiled with
numba: each equation function is registered with ``register_jitable`` (the python function stays
what it is; numba compiles it where jitted code calls it) and `point` is the one
``@njit(cache=True)`` entry. numba needs two things from us:

- the scalar meaning of the two `_xp` helpers whose numpy form returns arrays (``where``, ``sign1``);
- the parameters in a form it reads fast: `params_record` packs the .tir parameters, the derived
  constants and the useMode flags into a one-element numpy structured array, from which numba
  reads ``p.PCX1`` as a struct field. Measured (issue 17): passing a 330-field namedtuple, numpy
  record or object costs about 60 us per call (numba types it afresh each time), the array about
  1 us. The record also serves as ``m``: it carries ``limits``, ``alpha_star`` and ``turn_slip``.
  Its fields are the same for every .tir file (`params_record`), so `point` compiles once.

numba's on-disk cache (``cache=True``) is keyed by this file's time stamp and the argument types,
not by the equation modules it pulls in. So the record's dtype carries a field named after a digest
of the equation sources: an edited equation changes the argument type, and numba compiles afresh
instead of loading stale machine code.

Where the cache lives: numba writes it next to this file (``__pycache__``) when that can be written,
else in the user's cache folder (``~/.cache/numba``), or in ``NUMBA_CACHE_DIR`` when that is set. An
install that can write neither (a read-only site-packages run by a user without a home, e.g. a
service account or a read-only container) made numba refuse the decoration, and so the import of
this module ("cannot cache function: no locator available"). `_compiled` then caches in a private
per-user folder of the temporary directory (`fallback_cache_dir`) instead.

``error_model="numpy"``: 1/0 gives inf and 0/0 NaN, as on the array path, instead of raising; the
compiled and the array path give the same numbers (test_mf_subset.py, test_mf_properties.py).
Costs (README, performance): importing numba ~0.5 s; compiling `point` ~10-20 s the first time on a
machine, then ~0.5 s to load it from the cache.
"""
from __future__ import annotations

import hashlib
import inspect
import os
import stat
import tempfile
import types
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterable

import numba
import numpy as np
from numba import njit
from numba.core import types as nbtypes
from numba.extending import overload, register_jitable

from . import _xp, contact, forces, inputs, moments, radius, relaxation, solver, turnslip

EQUATION_MODULES = (_xp, inputs, turnslip, forces, moments, radius, contact, relaxation, solver)
MODE_FLAGS = ("limits", "alpha_star", "turn_slip")


@overload(_xp.where)
def _where_scalar(condition, a, b):  # type: ignore[no-untyped-def]  # numba matches it to the lambda's, annotations too
    if isinstance(condition, nbtypes.Boolean):
        return lambda condition, a, b: a if condition else b
    return None


@overload(_xp.sign1)
def _sign1_scalar(x):  # type: ignore[no-untyped-def]  # numba matches it to the lambda's, annotations too
    if isinstance(x, nbtypes.Number):
        return lambda x: -1.0 if x < 0.0 else 1.0
    return None


def _register_equations() -> None:
    for module in EQUATION_MODULES:
        for value in vars(module).values():
            if (isinstance(value, types.FunctionType) and value.__module__ == module.__name__
                    and value not in (_xp.where, _xp.sign1)):
                register_jitable(value)


_register_equations()


@lru_cache(maxsize=1)
def equations_digest() -> str:
    """A digest of the equation modules' source (part of the record's dtype, see the docstring)."""
    text = "".join(inspect.getsource(module) for module in EQUATION_MODULES)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def params_record(params: Any, modes: Any, fields: Iterable[str]) -> np.ndarray:
    """`params`' attributes named in `fields` and the mode flags as a one-element structured array.

    `fields` is the same for every .tir file (MagicFormula passes MFEVAL_DEFAULTS' names and the
    derived constants), so that every file gives the same record type and `point` compiles once,
    not once per set of extra keys a file happens to carry.
    """
    values = {k: getattr(params, k) for k in sorted(fields)}
    values.update({flag: bool(getattr(modes, flag)) for flag in MODE_FLAGS})
    values[f"equations_{equations_digest()}"] = True
    record = np.zeros(1, dtype=_record_dtype(tuple((k, isinstance(v, bool)) for k, v in values.items())))
    for key, value in values.items():
        record[key] = value
    return record


@lru_cache(maxsize=8)
def _record_dtype(fields: tuple[tuple[str, bool], ...]) -> np.dtype:
    """One dtype object per field list, shared by every record: numba's dispatcher types an argument
    of a dtype it has seen fast (~1 us) and a new, merely equal dtype object slowly (~12 us, measured:
    a second MagicFormula's point calls were 14 us instead of 2 us)."""
    return np.dtype([(name, np.bool_ if is_flag else np.float64) for name, is_flag in fields])


def fallback_cache_dir() -> Path:
    """A cache folder only this user can write: numba's cache files are pickles, so a folder another
    user could plant files in (a fixed name in a shared /tmp) must not be used; then a fresh one."""
    folder = Path(tempfile.gettempdir()) / f"tyre_node-numba-{os.getuid()}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        st = folder.lstat()
        if stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o077:
            return folder
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix="tyre_node-numba-"))


def _compiled(function: Callable[..., Any]) -> Any:
    """`function` under ``njit(cache=True)``; cached in `fallback_cache_dir` where numba finds no
    writable cache folder of its own (module docstring)."""
    try:
        return njit(cache=True, error_model="numpy")(function)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available for file ..."
        numba.config.CACHE_DIR = str(fallback_cache_dir())  # type: ignore[attr-defined]  # set by numba.config from the environment
        return njit(cache=True, error_model="numpy")(function)


@_compiled
def point(record: np.ndarray, Fz: float, kappa: float, alpha: float, gamma: float, phit: float, Vx: float,
          P: float, omega: float, road_friction: float, radii: bool) -> tuple:
    """`solver.solve` at one operating point (floats; omega 0 = solve it): OUTPUT_COLUMNS + limited."""
    p = record[0]
    return solver.solve(p, p, Fz, kappa, alpha, gamma, phit, Vx, P, omega, road_friction, radii)
