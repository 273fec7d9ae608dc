"""Steady-state Magic Formula 5.2 / 6.1 / 6.2 (Pacejka 2012; Besselink et al. 2010), as MFeval 4.0.

>>> from tyre_node.physics.tir import read_tir
>>> mf = MagicFormula(read_tir("config/tyres/PacejkaBook_Defaults.tir"), use_mode=111)
>>> r = mf.evaluate(Fz=4000.0, kappa=0.05, alpha=0.02)        # numpy-broadcast arrays or floats
>>> r.Fx, r.Fy, r["2a"], r.limited
>>> p = mf.evaluate_point(4000.0, 0.05, 0.02, 0.0, 0.0, 16.7, 220000.0)   # python floats, fast
>>> w = mf.evaluate_point(4000.0, 0.05, 0.02, outputs=WHEEL_OUTPUTS)     # only what a wheel needs
>>> point = mf.point_kernel(WHEEL_OUTPUTS)                               # the same, least overhead

Inputs (SI, ISO-W axes, angles in rad): Fz, kappa, alpha, gamma, phit (turn slip, 1/m), Vx
(None -> LONGVL), P (None or 0 -> INFLPRES; INFLPRES defaults to NOMPRES), omega (None or 0 ->
solved from omega = (1 + kappa) Vx / Re, as MFeval), road_friction (a road mu scale that multiplies
LMUX and LMUY for that evaluation -- the MF-Tyre way to model road friction; must be > 0; 1.0
reproduces MFeval exactly).

Outputs are MFeval's (see OUTPUT_COLUMNS) except its finite-difference instKya; `limited` is True
where the limit checks clipped an input (slip, camber, load, pressure outside the .tir ranges).

`outputs=` (a sequence of attribute or column names, e.g. WHEEL_OUTPUTS) asks for a subset: the result
is a `result_type(outputs)` named tuple with just those fields, each equal to the full evaluation's.
A subset without Re, omega, rho, Rl and Cz skips the radius computations (``solve(..., radii=False)``).

Two paths, one set of equations: `evaluate` runs `solver.solve` on numpy arrays as written;
`evaluate_point` and `point_kernel` run the same functions compiled by numba (kernel.py).
"""
from __future__ import annotations

import copy
import math
from collections import namedtuple
from functools import lru_cache
from operator import itemgetter
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from tyre_node.physics.tir import MFEVAL_DEFAULTS, TyreProperties

from . import kernel
from .inputs import EPSILON
from .modes import Modes, parse_use_mode
from .solver import solve

__all__ = ["MagicFormula", "MFResult", "OUTPUT_COLUMNS", "WHEEL_OUTPUTS", "Modes", "parse_use_mode", "result_type"]

OUTPUT_COLUMNS = ["Fx", "Fy", "Fz", "Mx", "My", "Mz", "kappa", "alpha", "gamma", "phit", "Vx", "P", "Re",
                  "rho", "2a", "t", "mux", "muy", "omega", "Rl", "2b", "Mzr", "Cx", "Cy", "Cz", "Kya",
                  "sigmax", "sigmay", "Kxk"]
_ATTRIBUTES = [c if c[0].isalpha() else c[1:] + c[0] for c in OUTPUT_COLUMNS]  # "2a" -> "a2"
_INDEX = {**{c: i for i, c in enumerate(OUTPUT_COLUMNS)}, **{a: i for i, a in enumerate(_ATTRIBUTES)},
          "limited": len(OUTPUT_COLUMNS)}
_CHUNK = 8192  # batch points per pass: keeps the temporaries in cache
_RADIUS_OUTPUTS = frozenset(_INDEX[c] for c in ("Re", "omega", "rho", "Rl", "Cz"))
# what `solve(..., moments=False)` still gives: the forces and what comes with them
_FORCE_OUTPUTS = frozenset(_INDEX[c] for c in ("Fx", "Fy", "Fz", "kappa", "alpha", "gamma", "phit", "Vx", "P",
                                               "Re", "omega", "mux", "muy", "Kya", "Kxk"))


class MFResult(namedtuple("_MFResultFields", _ATTRIBUTES + ["limited"])):  # type: ignore[misc]  # fields from OUTPUT_COLUMNS
    """One attribute per output (``a2``/``b2`` for "2a"/"2b"); ``r["2a"]`` works too."""

    __slots__ = ()
    columns = tuple(OUTPUT_COLUMNS)

    def __getitem__(self, key: Any) -> Any:
        if isinstance(key, str):
            return tuple.__getitem__(self, _INDEX[key])
        return tuple.__getitem__(self, key)

    def as_dict(self) -> dict[str, Any]:
        """Output column name -> value, in OUTPUT_COLUMNS order (without `limited`)."""
        return {c: tuple.__getitem__(self, i) for i, c in enumerate(OUTPUT_COLUMNS)}


WHEEL_OUTPUTS: tuple[str, ...] = ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "Kxk", "Kya", "a2", "mux", "muy",
                                  "sigmax", "sigmay", "limited")
"""What one wheel's evaluation (physics/wheel.py: wrench, brush twin, relaxation lengths) reads."""


@lru_cache(maxsize=None)
def _subset(outputs: tuple[str, ...]) -> tuple[tuple[int, ...], type]:
    names = []
    for name in outputs:
        if not isinstance(name, str) or name not in _INDEX:
            raise ValueError(f"unknown Magic Formula output {name!r}; choose from {_ATTRIBUTES + ['limited']}")
        index = _INDEX[name]
        names.append("limited" if index == len(OUTPUT_COLUMNS) else _ATTRIBUTES[index])
    if len(set(names)) != len(names):
        raise ValueError(f"outputs named twice in {list(outputs)}")
    keep = tuple(_INDEX[n] for n in names)
    base = namedtuple("_MFSubsetFields", names)  # type: ignore[misc]  # the caller's subset
    result = type("MFSubset", (base,), {"__slots__": (), "__getitem__": _get_by_name,
                                        "__doc__": f"Magic Formula outputs {', '.join(names)}."})
    return keep, result


def _get_by_name(self: tuple, key: Any) -> Any:
    if isinstance(key, str):
        return getattr(self, _ATTRIBUTES[_INDEX[key]] if _INDEX[key] < len(OUTPUT_COLUMNS) else "limited")
    return tuple.__getitem__(self, key)


def result_type(outputs: Sequence[str]) -> type:
    """The named tuple class `evaluate(..., outputs=outputs)` returns (fields: attribute names)."""
    return _subset(tuple(outputs))[1]


# Parameters that _Params turns into derived constants (Fz0', 1/VXLOW, 1/FZMIN, 1/(PTY2 Fz0'), Q_FZ1,
# the MF 5.2 contact-length defaults): varying them needs a new MagicFormula, not `evaluate_with`.
DERIVED_INPUTS = frozenset({"LFZO", "FNOMIN", "VXLOW", "FZMIN", "PTY2", "VERTICAL_STIFFNESS", "UNLOADED_RADIUS",
                            "Q_FZ2", "Q_A1", "Q_A2", "FITTYP"})


class _Params:
    """The .tir parameters as attributes, plus the parameter-only quantities the equations need."""

    DERIVED = ("is_mf52", "is_mf61", "is_mf62", "Fz0_prime", "EPSILON_X", "EPSILON_K", "EPSILON_Y", "inv_VXLOW",
               "inv_FZMIN", "inv_PTYfzn", "Q_FZ1", "Q_A1_eff", "Q_A2_eff")
    """What __init__ computes beyond the file's values (test_mf_subset keeps this list complete)."""
    RECORD_FIELDS = tuple(sorted(set(MFEVAL_DEFAULTS) | set(DERIVED)))
    """What the compiled point path reads (kernel.params_record): the same for every file."""

    if TYPE_CHECKING:  # the .tir coefficients (PCX1, FNOMIN, ...) are set by name from the file
        def __getattr__(self, name: str) -> float: ...

    def __init__(self, tp: TyreProperties) -> None:
        for key, value in tp.params.items():
            setattr(self, key, float(value))
        self.is_mf52 = tp.mf_version == "5.2"
        self.is_mf61 = tp.mf_version == "6.1"
        self.is_mf62 = tp.mf_version == "6.2"
        self.Fz0_prime = self.LFZO * self.FNOMIN  # (4.E1)
        self.EPSILON_X = self.EPSILON_K = self.EPSILON_Y = EPSILON
        self.inv_VXLOW = _inverse(self.VXLOW)
        self.inv_FZMIN = _inverse(self.FZMIN)
        self.inv_PTYfzn = _inverse(self.PTY2 * self.Fz0_prime)
        root = (self.VERTICAL_STIFFNESS * self.UNLOADED_RADIUS / self.FNOMIN) ** 2 - 4.0 * self.Q_FZ2
        if not root > 0.0:
            raise ValueError(f"{tp.name}: Q_FZ2 = {self.Q_FZ2:g} is too large for VERTICAL_STIFFNESS "
                             "(no linear load-deflection term Q_FZ1)")
        self.Q_FZ1 = math.sqrt(root)  # (4) rearranged
        self.Q_A1_eff, self.Q_A2_eff = self.Q_A1, self.Q_A2
        if self.Q_A1 == 0.0 and self.Q_A2 == 0.0:  # MFeval's fitted MF 5.2 contact length defaults
            y = math.log10(self.UNLOADED_RADIUS * (self.VERTICAL_STIFFNESS / self.FNOMIN))
            self.Q_A1_eff = -0.0388 * y ** 3 + 0.2509 * y ** 2 + -0.6283 * y + 0.6279
            self.Q_A2_eff = 1.693 * self.Q_A1_eff ** 2


def _inverse(x: float) -> float:
    return 1.0 / x if x != 0.0 else math.inf


class MagicFormula:
    """A Magic Formula model of one .tir file in one useMode (111 = combined slip, limit checks on)."""

    def __init__(self, tp: TyreProperties, use_mode: int = 111) -> None:
        self.tp = tp
        self.modes = parse_use_mode(use_mode)
        self.use_mode = self.modes.use_mode
        try:
            self._p = _Params(tp)
        except OverflowError:
            # read_tir's SANE_RANGES exclude this; a hand-built TyreProperties may not
            raise ValueError(f"{tp.name}: parameter magnitudes overflow the model's derived constants "
                             "(FNOMIN, UNLOADED_RADIUS, VERTICAL_STIFFNESS: see tir.SANE_RANGES)") from None
        self._record = kernel.params_record(self._p, self.modes, _Params.RECORD_FIELDS)  # the compiled path's
        self._points: dict[tuple[str, ...], Callable[..., Any]] = {}
        self._last_outputs: Any = None  # identity cache of the last `outputs` argument
        self._last_point: Any = None

    def warm_up(self, outputs: Sequence[str] | None = None) -> "MagicFormula":
        """Compile (first time on a machine, ~10-20 s) or load (~0.5 s) the compiled point path now,
        instead of on the first `evaluate_point` call -- e.g. before a node starts serving."""
        self.evaluate_point(self._p.FNOMIN, 0.0, 0.0)
        if outputs is not None:
            self.point_kernel(outputs)
        return self

    @property
    def version(self) -> str:
        return self.tp.mf_version

    def evaluate(self, Fz: Any, kappa: Any, alpha: Any, gamma: Any = 0.0, phit: Any = 0.0, Vx: Any = None,
                 P: Any = None, omega: Any = None, road_friction: Any = 1.0,
                 outputs: Sequence[str] | None = None) -> Any:
        """Vectorised evaluation; inputs broadcast like numpy, outputs are float arrays of that shape.

        outputs: None -> an MFResult of everything; a subset of names -> a `result_type(outputs)`.
        """
        return self._evaluate(self._p, Fz, kappa, alpha, gamma, phit, Vx, P, omega, road_friction, outputs)

    def _evaluate(self, p: "_Params", Fz: Any, kappa: Any, alpha: Any, gamma: Any, phit: Any, Vx: Any, P: Any,
                  omega: Any, road_friction: Any, outputs: Sequence[str] | None) -> Any:
        keep: tuple[int, ...] | None
        result: type
        if outputs is None:
            keep, result, radii, moments = None, MFResult, True, True
        else:
            keep, result = _subset(tuple(outputs))
            radii = not _RADIUS_OUTPUTS.isdisjoint(keep)
            moments = not _FORCE_OUTPUTS.issuperset(keep)
        args = [Fz, kappa, alpha, gamma, phit, p.LONGVL if Vx is None else Vx,
                p.INFLPRES if P is None else P, road_friction]
        if omega is not None:
            args.append(omega)
        arrays = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in args))
        shape = arrays[0].shape
        flat = [np.ascontiguousarray(a).reshape(-1) for a in arrays]
        n = flat[0].size
        columns = range(len(OUTPUT_COLUMNS) + 1) if keep is None else keep
        outs = [np.empty(n, dtype=bool) if i == len(OUTPUT_COLUMNS) else np.empty(n) for i in columns]
        with np.errstate(all="ignore"):
            for start in range(0, n, _CHUNK):
                part = [a[start:start + _CHUNK] for a in flat]
                omega_part = part[8] if omega is not None else None
                values = solve(p, self.modes, part[0], part[1], part[2], part[3], part[4], part[5],
                               part[6], omega_part, part[7], radii, moments)
                for out, i in zip(outs, columns, strict=True):
                    out[start:start + _CHUNK] = values[i]
        return tuple.__new__(result, [o.reshape(shape) for o in outs])

    def evaluate_with(self, values: Mapping[str, float], outputs: Sequence[str], Fz: Any, kappa: Any, alpha: Any,
                      gamma: Any = 0.0, phit: Any = 0.0, Vx: Any = None, P: Any = None, omega: Any = None,
                      road_friction: Any = 1.0) -> Any:
        """`evaluate(..., outputs=outputs)` with the parameters `values` (NAME -> value) in place of the
        file's, without building a new model (a fitter's trial). Names that enter the model's derived
        constants (`DERIVED_INPUTS`) cannot be varied this way: build a new MagicFormula for them."""
        fixed = set(values) & DERIVED_INPUTS
        if fixed:
            raise ValueError(f"{sorted(fixed)} enter derived constants: build a new MagicFormula instead")
        unknown = [n for n in values if not hasattr(self._p, n)]
        if unknown:
            raise ValueError(f"unknown parameters {sorted(unknown)}")
        p = copy.copy(self._p)
        for name, value in values.items():
            setattr(p, name, float(value))
        return self._evaluate(p, Fz, kappa, alpha, gamma, phit, Vx, P, omega, road_friction, outputs)

    def evaluate_point(self, Fz: float, kappa: float, alpha: float, gamma: float = 0.0, phit: float = 0.0,
                       Vx: float | None = None, P: float | None = None, omega: float | None = None,
                       road_friction: float = 1.0, outputs: Sequence[str] | None = None) -> Any:
        """One operating point with python floats: the node's hot path. Same numbers as `evaluate`.

        outputs: as `evaluate`'s. Passing the same tuple object each time (e.g. WHEEL_OUTPUTS) is
        cheapest; `point_kernel(outputs)` is cheaper still.
        """
        if outputs is not None:
            point = self._last_point if outputs is self._last_outputs else self.point_kernel(outputs)
            return point(Fz, kappa, alpha, gamma, phit, Vx, P, omega, road_friction)
        p = self._p
        values = kernel.point(self._record, float(Fz), float(kappa), float(alpha), float(gamma), float(phit),
                              p.LONGVL if Vx is None else float(Vx), p.INFLPRES if P is None else float(P),
                              0.0 if omega is None else float(omega), float(road_friction), True)
        return tuple.__new__(MFResult, values)

    def point_kernel(self, outputs: Sequence[str] = WHEEL_OUTPUTS) -> Callable[..., Any]:
        """A function ``point(Fz, kappa, alpha, gamma=0, phit=0, Vx=None, P=None, omega=None,
        road_friction=1)`` -> `result_type(outputs)`: `evaluate_point(..., outputs=outputs)` without
        the per-call look-ups (compiled on the first request, then cached)."""
        key = tuple(outputs)
        point = self._points.get(key)
        if point is None:
            point = self._points[key] = self._make_point(key)
        self._last_outputs, self._last_point = outputs, point
        return point

    def _make_point(self, outputs: tuple[str, ...]) -> Callable[..., Any]:
        keep, result = _subset(outputs)
        record, compiled = self._record, kernel.point
        radii = not _RADIUS_OUTPUTS.isdisjoint(keep)
        pick = itemgetter(*keep) if len(keep) > 1 else (lambda values: (values[keep[0]],))
        new = tuple.__new__
        default_vx, default_p = self._p.LONGVL, self._p.INFLPRES

        def point(Fz: float, kappa: float, alpha: float, gamma: float = 0.0, phit: float = 0.0,
                  Vx: float | None = None, P: float | None = None, omega: float | None = None,
                  road_friction: float = 1.0) -> Any:
            values = compiled(record, float(Fz), float(kappa), float(alpha), float(gamma), float(phit),
                              default_vx if Vx is None else float(Vx), default_p if P is None else float(P),
                              0.0 if omega is None else float(omega), float(road_friction), radii)
            return new(result, pick(values))

        point.__doc__ = f"{result.__doc__} at one operating point (python floats)."
        return point

    def __repr__(self) -> str:
        return f"MagicFormula({self.tp.name!r}, MF {self.version}, use_mode={self.use_mode})"
