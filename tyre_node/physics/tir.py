"""TNO / TYDEX tyre property file (.tir) reader.

Reads the files MF-Tyre, MSC Adams (PAC2002) and MFeval read:

- ``[SECTION]`` headers, ``KEY = value $comment`` lines, quoted strings, comment lines starting
  with ``$`` or ``!``, CRLF / LF / CR line ends, Fortran ``D`` exponents;
- table sections (``[SHAPE]`` and any section holding ``{header}`` plus number rows) are kept
  out of the parameters;
- ``[UNITS]`` (LENGTH, FORCE, ANGLE, MASS, TIME and the optional PRESSURE) with conversion of every
  dimensional parameter to SI. Magic Formula coefficients are dimensionless by definition (they are
  fitted on SI inputs with angles in radians) and are never converted -- as in MF-Tyre;
- FILE_VERSION 2 and 3; FITTYP 5 / 6 / 21 (MF 5.2), 61 (MF 6.1), 62 (MF 6.2); a file without FITTYP
  whose PROPERTY_FILE_FORMAT is 'PAC2002', 'MF_05' or 'MF-TYRE' is MF 5.2.

Missing optional parameters take MFeval 4.0's defaults (``readTIR.m``: scaling factors L* = 1, most
coefficients 0, a few non-zero ones). FITTYP (or a format implying it), FNOMIN, UNLOADED_RADIUS and
LONGVL are required; they, VERTICAL_STIFFNESS and NOMPRES must lie in physically sane ranges
(`SANE_RANGES`, SI). Any problem raises `TirError`, naming the file, the line and what is wrong;
a file is never half read.

The file is untrusted input: parsing is linear in its size (no backtracking regular expression),
lines end only at CR LF, LF or CR (as an editor counts them), and a file above `MAX_FILE_BYTES` or
a non-comment line above `MAX_LINE_CHARS` is refused. `read_tir` reads through
`tyre_node.files`: it never blocks (a FIFO, device or folder is refused after opening it).
"""
from __future__ import annotations

import hashlib
import math
import re
from pathlib import Path
from types import MappingProxyType
from typing import Iterator, Mapping

from tyre_node.files import FileRefused, read_regular_file

__all__ = ["TirError", "TyreProperties", "read_tir", "parse_tir", "si_factor", "MFEVAL_DEFAULTS", "REQUIRED_KEYS",
           "SANE_RANGES", "MAX_FILE_BYTES", "MAX_LINE_CHARS"]


class TirError(ValueError):
    """A .tir file that cannot be read. ``str()`` gives ``file:line: what is wrong: what the file
    says there`` (for the file's owner, e.g. `tyre mf`); ``reason`` the same without the file's
    content (``shown``), for a node's refusal, which any peer on the DDS domain can read."""

    def __init__(self, path: str, line: int | None, message: str, shown: str = "") -> None:
        self.path, self.line, self.message, self.shown = path, line, message, shown
        where = f"{path}:{line}" if line else path
        self.reason = f"{where}: {message}"
        super().__init__(f"{self.reason}: {shown}" if shown else self.reason)


# MFeval 4.0 readTIR.m defaults for parameters a file may omit (SI units). Values that are strings
# in the file (FILE_TYPE, TYRESIDE, ...) are not in here; they live in `TyreProperties.strings`.
MFEVAL_DEFAULTS: dict[str, float] = {
    # [MODEL]
    "LONGVL": 16.7, "VXLOW": 1.0, "ROAD_INCREMENT": 0.01, "ROAD_DIRECTION": 1.0, "USER_SUB_ID": 815.0,
    "N_TIRE_STATES": 4.0, "USE_MODE": 124.0, "HMAX_LOCAL": 2.5e-4, "TIME_SWITCH_INTEG": 0.1,
    "FILE_VERSION": 3.0,
    # [DIMENSION]
    "UNLOADED_RADIUS": 0.3135, "WIDTH": 0.205, "ASPECT_RATIO": 0.6, "RIM_RADIUS": 0.1905, "RIM_WIDTH": 0.152,
    # [OPERATING_CONDITIONS]
    "INFLPRES": 220000.0, "NOMPRES": 220000.0,
    # [INERTIA]
    "MASS": 9.3, "IXX": 0.391, "IYY": 0.736, "BELT_MASS": 7.0, "BELT_IXX": 0.34, "BELT_IYY": 0.6,
    "GRAVITY": -9.81,
    # [VERTICAL]
    "FNOMIN": 4000.0, "VERTICAL_STIFFNESS": 200000.0, "VERTICAL_DAMPING": 50.0, "MC_CONTOUR_A": 0.5,
    "MC_CONTOUR_B": 0.5, "BREFF": 8.4, "DREFF": 0.27, "FREFF": 0.07, "Q_RE0": 1.0, "Q_V1": 0.0, "Q_V2": 0.0,
    "Q_FZ2": 1.0e-4, "Q_FCX": 0.0, "Q_FCY": 0.0, "Q_CAM": 0.0, "PFZ1": 0.0, "BOTTOM_OFFST": 0.01,
    "BOTTOM_STIFF": 2000000.0,
    # [STRUCTURAL]
    "LONGITUDINAL_STIFFNESS": 300000.0, "LATERAL_STIFFNESS": 100000.0, "YAW_STIFFNESS": 5000.0,
    "FREQ_LONG": 80.0, "FREQ_LAT": 40.0, "FREQ_YAW": 50.0, "FREQ_WINDUP": 70.0, "DAMP_LONG": 0.04,
    "DAMP_LAT": 0.04, "DAMP_YAW": 0.04, "DAMP_WINDUP": 0.04, "DAMP_RESIDUAL": 0.002, "DAMP_VLOW": 0.001,
    "Q_BVX": 0.0, "Q_BVT": 0.0, "PCFX1": 0.0, "PCFX2": 0.0, "PCFX3": 0.0, "PCFY1": 0.0, "PCFY2": 0.0,
    "PCFY3": 0.0, "PCMZ1": 0.0,
    # [CONTACT_PATCH]
    "Q_RA1": 0.5, "Q_RA2": 1.0, "Q_RB1": 1.0, "Q_RB2": -1.0, "ELLIPS_SHIFT": 0.8, "ELLIPS_LENGTH": 1.0,
    "ELLIPS_HEIGHT": 1.0, "ELLIPS_ORDER": 1.8, "ELLIPS_MAX_STEP": 0.025, "ELLIPS_NWIDTH": 10.0,
    "ELLIPS_NLENGTH": 10.0,
    # ranges
    "PRESMIN": 10000.0, "PRESMAX": 1000000.0, "FZMIN": 100.0, "FZMAX": 10000.0, "KPUMIN": -1.5,
    "KPUMAX": 1.5, "ALPMIN": -1.5, "ALPMAX": 1.5, "CAMMIN": -0.175, "CAMMAX": 0.175,
    # [SCALING_COEFFICIENTS]
    **{k: 1.0 for k in ("LFZO LCX LMUX LEX LKX LHX LVX LCY LMUY LEY LKY LHY LVY LTR LRES LXAL LYKA LVYKA "
                        "LS LKYC LKZC LVMX LMX LMY LMP LSGKP LSGAL").split()},
    # [LONGITUDINAL_COEFFICIENTS]
    "PCX1": 1.65, "PDX1": 1.3, "PDX2": -0.15, "PDX3": 0.0, "PEX1": 0.0, "PEX2": 0.0, "PEX3": 0.0,
    "PEX4": 0.0, "PKX1": 20.0, "PKX2": 0.0, "PKX3": 0.0, "PHX1": 0.0, "PHX2": 0.0, "PVX1": 0.0, "PVX2": 0.0,
    "PPX1": 0.0, "PPX2": 0.0, "PPX3": 0.0, "PPX4": 0.0, "RBX1": 20.0, "RBX2": 15.0, "RBX3": 0.0,
    "RCX1": 1.0, "REX1": 0.0, "REX2": 0.0, "RHX1": 0.0,
    # [OVERTURNING_COEFFICIENTS]
    "QSX1": 0.0, "QSX2": 0.0, "QSX3": 0.0, "QSX4": 5.0, "QSX5": 1.0, "QSX6": 10.0, "QSX7": 0.0,
    "QSX8": 0.0, "QSX9": 0.4, "QSX10": 0.0, "QSX11": 5.0, "QSX12": 0.0, "QSX13": 0.0, "QSX14": 0.0,
    "PPMX1": 0.0,
    # [LATERAL_COEFFICIENTS]
    "PCY1": 1.3, "PDY1": 1.1, "PDY2": -0.15, "PDY3": 0.0, "PEY1": 0.0, "PEY2": 0.0, "PEY3": 0.0,
    "PEY4": 0.0, "PEY5": 0.0, "PKY1": -20.0, "PKY2": 1.0, "PKY3": 0.0, "PKY4": 2.0, "PKY5": 0.0,
    "PKY6": -1.0, "PKY7": 0.0, "PHY1": 0.0, "PHY2": 0.0, "PVY1": 0.0, "PVY2": 0.0, "PVY3": 0.0,
    "PVY4": 0.0, "PPY1": 0.0, "PPY2": 0.0, "PPY3": 0.0, "PPY4": 0.0, "PPY5": 0.0, "RBY1": 10.0,
    "RBY2": 10.0, "RBY3": 0.0, "RBY4": 0.0, "RCY1": 1.0, "REY1": 0.0, "REY2": 0.0, "RHY1": 0.0,
    "RHY2": 0.0, "RVY1": 0.0, "RVY2": 0.0, "RVY3": 0.0, "RVY4": 20.0, "RVY5": 2.0, "RVY6": 10.0,
    # [ROLLING_COEFFICIENTS]
    "QSY1": 0.01, "QSY2": 0.0, "QSY3": 4.0e-4, "QSY4": 4.0e-5, "QSY5": 0.0, "QSY6": 0.0, "QSY7": 0.85,
    "QSY8": -0.4,
    # [ALIGNING_COEFFICIENTS]
    "QBZ1": 10.0, "QBZ2": 0.0, "QBZ3": 0.0, "QBZ4": 0.0, "QBZ5": 0.0, "QBZ9": 10.0, "QBZ10": 0.0,
    "QCZ1": 1.1, "QDZ1": 0.12, "QDZ2": 0.0, "QDZ3": 0.0, "QDZ4": 0.0, "QDZ6": 0.0, "QDZ7": 0.0,
    "QDZ8": -0.05, "QDZ9": 0.0, "QDZ10": 0.0, "QDZ11": 0.0, "QEZ1": 0.0, "QEZ2": 0.0, "QEZ3": 0.0,
    "QEZ4": 0.0, "QEZ5": 0.0, "QHZ1": 0.0, "QHZ2": 0.0, "QHZ3": 0.0, "QHZ4": 0.0, "PPZ1": 0.0, "PPZ2": 0.0,
    "SSZ1": 0.0, "SSZ2": 0.0, "SSZ3": 0.0, "SSZ4": 0.0,
    # [TURNSLIP_COEFFICIENTS]
    "PDXP1": 0.4, "PDXP2": 0.0, "PDXP3": 0.0, "PKYP1": 1.0, "PDYP1": 0.4, "PDYP2": 0.0, "PDYP3": 0.0,
    "PDYP4": 0.0, "PHYP1": 1.0, "PHYP2": 0.15, "PHYP3": 0.0, "PHYP4": -4.0, "PECP1": 0.5, "PECP2": 0.0,
    "QDTP1": 10.0, "QCRP1": 0.2, "QCRP2": 0.1, "QBRP1": 0.1, "QDRP1": 1.0,
    # MF 6.2 extras
    "SWITCH_INTEG": 0.0, "Q_FCY2": 0.0, "Q_CAM1": 0.0, "Q_CAM2": 0.0, "Q_CAM3": 0.0, "Q_FYS1": 0.0,
    "Q_FYS2": 0.0, "Q_FYS3": 0.0, "ENV_C1": 0.0, "ENV_C2": 0.0,
    # MF 5.2 extras
    "Q_A1": 0.0, "Q_A2": 0.0, "PHY3": 0.0, "PTX1": 0.0, "PTX2": 0.0, "PTX3": 0.0, "PTY1": 0.0, "PTY2": 0.0,
}

REQUIRED_KEYS = ("FNOMIN", "UNLOADED_RADIUS", "LONGVL")
# names a refusal may quote besides MFEVAL_DEFAULTS and _DIMENSIONS (they are not the file's content)
_KNOWN_WORDS = frozenset({*REQUIRED_KEYS, "FITTYP", "FILE_VERSION", "FILE_TYPE", "FILE_FORMAT", "PROPERTY_FILE_FORMAT",
                          "TYRESIDE", "LENGTH", "FORCE", "ANGLE", "MASS", "TIME", "PRESSURE"})
_POSITIVE_KEYS = ("FNOMIN", "UNLOADED_RADIUS", "LONGVL", "NOMPRES", "VERTICAL_STIFFNESS")
# Physically sane SI bounds (inclusive) for the scale parameters the equations divide by, square or
# take logs of: from a small robot tyre to the largest mining-truck tyre, with margin. Outside them a
# file is a unit mix-up or damage, and the model's derived constants would overflow or underflow.
SANE_RANGES: Mapping[str, tuple[float, float, str]] = MappingProxyType({
    "FNOMIN": (1.0, 1.0e7, "N"),
    "UNLOADED_RADIUS": (1.0e-2, 10.0, "m"),
    "VERTICAL_STIFFNESS": (1.0e2, 1.0e10, "N/m"),
    "LONGVL": (1.0e-2, 1.0e3, "m/s"),
    "NOMPRES": (1.0e3, 1.0e8, "Pa"),
})
# Real .tir files are tens of kB (the largest shipped one 26 kB) with lines under 200 characters; the
# caps bound memory, parse time and the size of error messages, and are far above anything a tyre file
# needs. The file cap also bounds what a model switch costs the node's serving thread: the parse runs
# in another thread but holds the GIL, and a 2 MiB file of parameters raised the p99 latency of 4
# wheels x 200 Hz to about 1 s while it was parsed; 512 KiB parse in about 0.15 s. Comment lines are
# skipped unread, so only the file cap applies to them.
MAX_FILE_BYTES = 512 * 1024
MAX_LINE_CHARS = 256 * 1024
_RANGES = (("FZMIN", "FZMAX"), ("KPUMIN", "KPUMAX"), ("ALPMIN", "ALPMAX"), ("CAMMIN", "CAMMAX"),
           ("PRESMIN", "PRESMAX"))

# FITTYP -> Magic Formula version. 5, 6 and 21 are all MF 5.x files evaluated with MF 5.2 equations.
_FITTYP_VERSION = {5: "5.2", 6: "5.2", 21: "5.2", 61: "6.1", 62: "6.2"}
_FORMAT_FITTYP = {"PAC2002": 6, "MF_05": 6, "MF-TYRE": 6, "MF_TYRE": 6}
_SUPPORTED_FILE_VERSIONS = (2.0, 3.0)
_TABLE_SECTIONS = {"SHAPE"}
_UNIT_KEYS = ("LENGTH", "FORCE", "ANGLE", "MASS", "TIME", "PRESSURE")

# Unit names (case-insensitive) -> SI factor, after MSC Adams' list of [UNITS] choices.
_UNIT_FACTORS: dict[str, dict[str, float]] = {
    "LENGTH": {"meter": 1.0, "meters": 1.0, "metre": 1.0, "m": 1.0, "km": 1e3, "kilometer": 1e3,
               "cm": 1e-2, "centimeter": 1e-2, "mm": 1e-3, "millimeter": 1e-3, "mile": 1609.344,
               "foot": 0.3048, "feet": 0.3048, "ft": 0.3048, "in": 0.0254, "inch": 0.0254},
    "FORCE": {"newton": 1.0, "n": 1.0, "kn": 1e3, "knewton": 1e3, "kilonewton": 1e3, "mn": 1e-3,
              "mnewton": 1e-3, "millinewton": 1e-3, "dan": 10.0, "dekanewton": 10.0,
              "pound_force": 4.4482216152605, "lbf": 4.4482216152605,
              "kpound_force": 4448.2216152605, "kip": 4448.2216152605, "kg_force": 9.80665,
              "kilogram_force": 9.80665, "dyne": 1e-5, "ounce_force": 0.27801385095378125},
    "ANGLE": {"radian": 1.0, "radians": 1.0, "rad": 1.0, "degree": math.pi / 180.0,
              "degrees": math.pi / 180.0, "deg": math.pi / 180.0},
    "MASS": {"kg": 1.0, "kilogram": 1.0, "gram": 1e-3, "g": 1e-3, "pound_mass": 0.45359237,
             "lbm": 0.45359237, "kpound_mass": 453.59237, "slug": 14.593902937206364,
             "ounce_mass": 0.028349523125, "tonne": 1e3, "ton": 1e3},
    "TIME": {"second": 1.0, "seconds": 1.0, "sec": 1.0, "s": 1.0, "milli": 1e-3, "millisecond": 1e-3,
             "ms": 1e-3, "min": 60.0, "minute": 60.0, "hour": 3600.0, "h": 3600.0},
    "PRESSURE": {"pascal": 1.0, "pa": 1.0, "kpascal": 1e3, "kpa": 1e3, "mpascal": 1e6, "mpa": 1e6,
                 "bar": 1e5, "mbar": 1e2, "psi": 6894.757293168361, "atm": 101325.0},
}

# Physical dimension of the parameters that carry units, as exponents of
# (LENGTH, FORCE, ANGLE, MASS, TIME, PRESSURE). Everything else is dimensionless.
_L, _F, _A, _M, _T, _P = range(6)


def _dim(**exps: int) -> tuple[int, ...]:
    order = ("L", "F", "A", "M", "T", "P")
    return tuple(exps.get(k, 0) for k in order)


_DIMENSIONS: dict[str, tuple[int, ...]] = {
    **{k: _dim(L=1) for k in ("UNLOADED_RADIUS", "WIDTH", "RIM_RADIUS", "RIM_WIDTH", "BOTTOM_OFFST",
                              "ROAD_INCREMENT", "ELLIPS_MAX_STEP")},
    **{k: _dim(L=1, T=-1) for k in ("LONGVL", "VXLOW")},
    **{k: _dim(F=1) for k in ("FNOMIN", "FZMIN", "FZMAX")},
    **{k: _dim(F=1, L=-1) for k in ("VERTICAL_STIFFNESS", "LONGITUDINAL_STIFFNESS", "LATERAL_STIFFNESS",
                                    "BOTTOM_STIFF")},
    "VERTICAL_DAMPING": _dim(F=1, T=1, L=-1),
    "YAW_STIFFNESS": _dim(F=1, L=1, A=-1),
    **{k: _dim(P=1) for k in ("INFLPRES", "NOMPRES", "PRESMIN", "PRESMAX")},
    **{k: _dim(A=1) for k in ("ALPMIN", "ALPMAX", "CAMMIN", "CAMMAX")},
    **{k: _dim(M=1) for k in ("MASS", "BELT_MASS")},
    **{k: _dim(M=1, L=2) for k in ("IXX", "IYY", "BELT_IXX", "BELT_IYY")},
    "GRAVITY": _dim(L=1, T=-2),
    **{k: _dim(T=1) for k in ("HMAX_LOCAL", "TIME_SWITCH_INTEG")},
    **{k: _dim(T=-1) for k in ("FREQ_LONG", "FREQ_LAT", "FREQ_YAW", "FREQ_WINDUP")},
}

# Each pattern has one way to match any text (no nested or adjacent overlapping repeats), so a
# failing match backtracks O(n), never O(n^2): a long digit run followed by junk is refused at once.
# ASCII digits only: float() would also take e.g. Arabic-Indic digits.
_KEY_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_SECTION_NAME_RE = re.compile(r"[A-Za-z0-9_\- ]+\Z")
_NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eEdD][+-]?[0-9]+)?\Z")
_WORD_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*\Z")
_LINE_END_RE = re.compile(r"\r\n|\r|\n")  # not str.splitlines(): that also splits at FF, VT, NEL, U+2028...


class TyreProperties(Mapping[str, float]):
    """The numeric parameters of one .tir file, in SI units, with MFeval's defaults filled in.

    A read-only mapping ``KEY -> float``; ``strings`` holds the text values (TYRESIDE, ...),
    ``units`` the file's original [UNITS], ``explicit`` the keys the file itself set.
    """

    __slots__ = ("path", "name", "sha256", "text", "fittyp", "mf_version", "strings", "units",
                 "explicit", "overrides", "_params")

    def __init__(self, *, path: str, sha256: str, text: str, params: Mapping[str, float],
                 strings: Mapping[str, str], units: Mapping[str, str], explicit: frozenset[str],
                 fittyp: int, overrides: Mapping[str, float] | None = None) -> None:
        self.path = path
        self.name = Path(path).name
        self.sha256 = sha256
        self.text = text
        self.fittyp = int(fittyp)
        self.mf_version = _FITTYP_VERSION[self.fittyp]
        self.strings = MappingProxyType(dict(strings))
        self.units = MappingProxyType(dict(units))
        self.explicit = explicit
        self.overrides = MappingProxyType(dict(overrides or {}))
        self._params = MappingProxyType(dict(params))

    @property
    def params(self) -> Mapping[str, float]:
        return self._params

    def __getitem__(self, key: str) -> float:
        return self._params[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._params)

    def __len__(self) -> int:
        return len(self._params)

    def __contains__(self, key: object) -> bool:
        return key in self._params

    def get(self, key: str, default: float | None = None) -> float | None:  # type: ignore[override]
        return self._params.get(key, default)

    @property
    def inflation_pressure(self) -> float:
        """INFLPRES, else NOMPRES, else 2.2e5 Pa: the pressure of a state that gives none (MF 5.2
        has no pressure terms, so any value is inert there)."""
        for key in ("INFLPRES", "NOMPRES"):
            value = self._params.get(key, 0.0)
            if value > 0.0:
                return value
        return 2.2e5

    def with_overrides(self, **overrides: float) -> "TyreProperties":
        """A copy with some numeric parameters replaced (e.g. ``LMUX=0.8`` for a mismatch study).

        Only known numeric keys may be overridden, with finite values; FITTYP cannot change.
        """
        params = dict(self._params)
        for key, value in overrides.items():
            if key not in params:
                raise KeyError(f"{self.name}: unknown parameter {key!r}")
            if key == "FITTYP":
                raise ValueError("FITTYP cannot be overridden")
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"{self.name}: override {key}={value} is not finite")
            params[key] = value
        _validate(self.path, params, None)
        return TyreProperties(path=self.path, sha256=self.sha256, text=self.text, params=params,
                              strings=self.strings, units=self.units, explicit=self.explicit,
                              fittyp=self.fittyp, overrides={**self.overrides, **overrides})

    def __repr__(self) -> str:
        return f"TyreProperties({self.name!r}, MF {self.mf_version}, FNOMIN={self['FNOMIN']:g} N)"


def read_tir(path: str | Path) -> TyreProperties:
    """Read a .tir file. Raises `TirError` (a ValueError) naming file and line on any problem."""
    path = str(path)
    try:
        data = read_regular_file(path, MAX_FILE_BYTES)  # never blocks: a FIFO or device is refused
    except FileRefused as exc:
        raise TirError(path, None, str(exc)) from None
    return parse_tir(data, path=path)


def parse_tir(source: str | bytes, path: str = "<string>") -> TyreProperties:
    """Parse .tir content (bytes or text). ``path`` is only used in messages and provenance."""
    data = source.encode("utf-8") if isinstance(source, str) else bytes(source)
    if len(data) > MAX_FILE_BYTES:
        raise TirError(path, None, f"cannot read file: larger than the {MAX_FILE_BYTES} byte limit, "
                                   "not a .tir file")
    text = _decode(path, data)
    raw, strings, units, key_lines = _scan(path, text)
    factors = _unit_factors(path, units, key_lines)
    fittyp = _fittyp(path, raw, strings, key_lines)
    params = dict(MFEVAL_DEFAULTS)
    for key, value in raw.items():
        params[key] = value * _conversion(key, factors)
    if "INFLPRES" not in raw and "NOMPRES" in raw:
        params["INFLPRES"] = params["NOMPRES"]  # operate at the nominal pressure when none is given
    params["FITTYP"] = float(fittyp)
    for key in REQUIRED_KEYS:
        if key not in raw:
            raise TirError(path, None, f"required parameter {key} is missing")
    _validate(path, params, key_lines)
    return TyreProperties(path=path, sha256=hashlib.sha256(data).hexdigest(), text=text, params=params,
                          strings=strings, units=units, explicit=frozenset(raw), fittyp=fittyp)


def si_factor(tp: TyreProperties, key: str) -> float:
    """SI value / file value of parameter `key` under the file's [UNITS] (1 for dimensionless ones):
    what a writer divides by to put an SI value back in the file's units."""
    return _conversion(key.upper(), _unit_factors(tp.path, tp.units, {}))


# ---------------------------------------------------------------------------------------------- helpers

def _decode(path: str, data: bytes) -> str:
    if b"\x00" in data:
        raise TirError(path, None, "binary data (NUL bytes): not a text .tir file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")  # old files carry the odd degree sign or umlaut in comments
    return text.lstrip("\ufeff")


def _scan(path: str, text: str) -> tuple[dict[str, float], dict[str, str], dict[str, str], dict[str, int]]:
    """One pass over the lines: numeric values, string values, [UNITS] entries, and where each key was."""
    numbers: dict[str, float] = {}
    strings: dict[str, str] = {}
    units: dict[str, str] = {}
    key_lines: dict[str, int] = {}
    section: str | None = None
    in_table = False
    for lineno, raw_line in enumerate(_LINE_END_RE.split(text), start=1):
        line = raw_line.strip()
        if not line or line[0] in "$!":
            continue
        if len(line) > MAX_LINE_CHARS:
            raise TirError(path, lineno, f"line of {len(line)} characters is longer than the "
                                         f"{MAX_LINE_CHARS} a .tir line may have", _show(line))
        if line[0] == "[":
            section = _section_name(path, lineno, line)
            in_table = section in _TABLE_SECTIONS
            continue
        if in_table or line[0] == "{":
            in_table = True  # a '{...}' header starts table data, which runs to the next section
            continue
        if "=" not in line:
            raise TirError(path, lineno, "expected 'KEY = value'", _show(line))
        key, value_text = (part.strip() for part in line.split("=", 1))
        if not _KEY_RE.match(key):
            raise TirError(path, lineno, "invalid parameter name", _show(key))
        key = key.upper()
        value = _value(path, lineno, key, value_text)
        if value is None:
            continue  # 'KEY =' with no value: TNO writes these for unused entries; treated as absent
        if section == "UNITS" and key in _UNIT_KEYS:
            if not isinstance(value, str):
                raise TirError(path, lineno, f"[UNITS] {key} must be a quoted unit name", repr(value))
            first = key_lines.get(f"UNITS.{key}")
            if first is not None:
                raise TirError(path, lineno, f"[UNITS] {key} is defined twice (first on line {first})")
            units[key] = value
            key_lines[f"UNITS.{key}"] = lineno
            continue
        if key in numbers or key in strings:
            raise TirError(path, lineno, f"{_known(key)} is defined twice (first on line {key_lines[key]})",
                           key)
        key_lines[key] = lineno
        if isinstance(value, str):
            if key in MFEVAL_DEFAULTS or key == "FITTYP":
                raise TirError(path, lineno, f"{key} must be a number", _show(value))
            strings[key] = value
        else:
            numbers[key] = value
    if section is None and not numbers:
        raise TirError(path, None, "no [SECTION] and no parameters: not a .tir file")
    return numbers, strings, units, key_lines


def _section_name(path: str, lineno: int, line: str) -> str:
    """``[NAME]`` with an optional trailing comment -> ``NAME`` (upper case)."""
    end = line.find("]")
    name = line[1:end].strip() if end > 0 else ""
    rest = line[end + 1:].strip() if end > 0 else ""
    if not _SECTION_NAME_RE.match(name) or (rest and rest[0] not in "$!"):
        raise TirError(path, lineno, "malformed section header", _show(line))
    return name.upper()


def _known(key: str) -> str:
    """`key` if it is a parameter this reader knows (its name is then no content of the file),
    else "a parameter"."""
    return key if key in MFEVAL_DEFAULTS or key in _DIMENSIONS or key in _KNOWN_WORDS else "a parameter"


def _show(text: str, limit: int = 60) -> str:
    """``repr`` of (the start of) a piece of the file, for an error message of bounded size."""
    return repr(text) if len(text) <= limit else f"{text[:limit]!r}... ({len(text)} characters)"


def _value(path: str, lineno: int, key: str, text: str) -> float | str | None:
    """Parse the right-hand side of ``KEY = value $comment``."""
    if text.startswith(("'", '"')):
        quote = text[0]
        end = text.find(quote, 1)
        if end < 0:
            raise TirError(path, lineno, f"{_known(key)}: unterminated string", _show(text))
        rest = text[end + 1:].strip()
        if rest and rest[0] not in "$!":
            raise TirError(path, lineno, f"{_known(key)}: unexpected text after the string", _show(rest))
        return text[1:end].strip()
    value = text.split("$", 1)[0].strip()
    if not value:
        return None
    if _NUMBER_RE.match(value):
        number = float(value.replace("D", "E").replace("d", "e"))
        if not math.isfinite(number):
            raise TirError(path, lineno, f"{_known(key)}: the value is not finite", _show(value))
        return number
    if key in MFEVAL_DEFAULTS or key == "FITTYP" or not _WORD_RE.match(value):
        raise TirError(path, lineno, f"{_known(key)}: the value is not a number", _show(value))
    return value  # an unquoted word such as TYRESIDE = LEFT


def _unit_factors(path: str, units: Mapping[str, str], key_lines: Mapping[str, int]) -> tuple[float, ...]:
    factors = []
    for name in _UNIT_KEYS:
        if name not in units:
            factors.append(float("nan") if name == "PRESSURE" else 1.0)
            continue
        table = _UNIT_FACTORS[name]
        unit = units[name].strip().lower().replace(" ", "_")
        if unit not in table:
            raise TirError(path, key_lines.get(f"UNITS.{name}"),
                           f"unknown {name} unit; known: {', '.join(sorted(table))}", _show(units[name]))
        factors.append(table[unit])
    if math.isnan(factors[_P]):
        factors[_P] = factors[_F] / factors[_L] ** 2  # no PRESSURE entry: force per area
    return tuple(factors)


def _conversion(key: str, factors: tuple[float, ...]) -> float:
    dims = _DIMENSIONS.get(key)
    if dims is None:
        return 1.0
    scale = 1.0
    for factor, exponent in zip(factors, dims, strict=True):
        if exponent:
            scale *= factor ** exponent
    return scale


def _fittyp(path: str, raw: Mapping[str, float], strings: Mapping[str, str],
            key_lines: Mapping[str, int]) -> int:
    version = raw.get("FILE_VERSION")
    if version is not None and version not in _SUPPORTED_FILE_VERSIONS:
        raise TirError(path, key_lines.get("FILE_VERSION"),
                       "FILE_VERSION is not supported (only 2 and 3)", f"{version:g}")
    if "FITTYP" in raw:
        fittyp = raw["FITTYP"]
        if fittyp != int(fittyp) or int(fittyp) not in _FITTYP_VERSION:
            raise TirError(path, key_lines.get("FITTYP"),
                           "FITTYP is not supported (5, 6, 21 = MF 5.2; 61 = MF 6.1; 62 = MF 6.2)", f"{fittyp:g}")
        return int(fittyp)
    fmt = strings.get("PROPERTY_FILE_FORMAT", "").upper()
    if fmt in _FORMAT_FITTYP:
        return _FORMAT_FITTYP[fmt]
    raise TirError(path, key_lines.get("PROPERTY_FILE_FORMAT"),
                   "no FITTYP, and PROPERTY_FILE_FORMAT does not imply a Magic Formula version",
                   repr(strings.get('PROPERTY_FILE_FORMAT', '(missing)')))


def _validate(path: str, params: Mapping[str, float], key_lines: Mapping[str, int] | None) -> None:
    def line(key: str) -> int | None:
        return key_lines.get(key) if key_lines else None

    for key in _POSITIVE_KEYS:
        if not params[key] > 0.0:
            raise TirError(path, line(key), f"{key} must be positive", f"{params[key]:g}")
    for key, (low, high, unit) in SANE_RANGES.items():
        if not low <= params[key] <= high:
            raise TirError(path, line(key), f"{key} (SI, after [UNITS] conversion) is outside the physically "
                                            f"sane range [{low:g}, {high:g}] {unit}", f"{params[key]:g} {unit}")
    for low_key, high_key in _RANGES:
        if params[low_key] > params[high_key]:
            raise TirError(path, line(low_key), f"{low_key} is above {high_key}",
                           f"{params[low_key]:g} > {params[high_key]:g}")
    if params["LFZO"] <= 0.0:
        raise TirError(path, line("LFZO"), "LFZO must be positive", f"{params['LFZO']:g}")
