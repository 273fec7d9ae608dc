"""Write the fitted .tir: the base file with the fitted values replaced in place.

Works on the base file's bytes, line by line (CR LF, LF or CR, as the reader splits them):

- a fitted name's line keeps its key, spacing and comment; only the number changes, written with
  Python's shortest round-trip repr (so the reader gets the exact float back) in the file's own
  units ([UNITS]; MF coefficients and scaling factors are dimensionless);
- a fitted name the base file does not list gets a new line at the end of its section;
- every other line, comment, section and the key order stay byte for byte; FILE_FORMAT, FITTYP and
  [UNITS] are never touched;
- a comment block at the top (``$`` lines, which every .tir reader skips) records who fitted it, when,
  from which bags (sha256), the parameter set, the RMSE before and after, and a warning if the fit
  did not converge;
- the file is written to a temporary file in the target folder and renamed over the target
  (atomic); an existing file is replaced only with `force`.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Mapping, Sequence

from tyre_node.files import write_atomic
from tyre_node.physics.tir import TyreProperties, parse_tir, si_factor

_KEY_LINE = re.compile(rb"^(?P<lead>\s*)(?P<key>[A-Za-z_][A-Za-z0-9_]*)(?P<eq>\s*=\s*)(?P<value>[^\s$!]*)")


class TirWriteError(ValueError):
    """The fitted file cannot be written (target exists, section missing, round trip fails)."""


def _section_for(name: str) -> str:
    if name in ("LONGITUDINAL_STIFFNESS", "LATERAL_STIFFNESS") or name.startswith("PCF"):
        return "STRUCTURAL"
    if name.startswith("L"):
        return "SCALING_COEFFICIENTS"
    if name.startswith("Q"):
        return "ALIGNING_COEFFICIENTS"
    if name[:1] in "PR" and name[2:3] == "X":
        return "LONGITUDINAL_COEFFICIENTS"
    if name[:1] in "PR" and name[2:3] == "Y":
        return "LATERAL_COEFFICIENTS"
    raise TirWriteError(f"no .tir section known for {name}")


def format_value(value: float) -> bytes:
    """The shortest text that reads back as exactly `value`."""
    if not math.isfinite(value):
        raise TirWriteError(f"cannot write a non-finite value {value!r}")
    return repr(float(value)).encode("ascii")


def _split_lines(data: bytes) -> list[tuple[bytes, bytes]]:
    """(content, line end) pairs; the last line may have no end. `bytes.splitlines` splits at CR LF,
    CR and LF only, as the reader does (`str.splitlines` would also split at FF, VT, ...)."""
    return [(line.rstrip(b"\r\n"), line[len(line.rstrip(b"\r\n")):]) for line in data.splitlines(keepends=True)]


def _dominant_end(lines: list[tuple[bytes, bytes]]) -> bytes:
    ends = [e for _, e in lines if e]
    return max(set(ends), key=ends.count) if ends else b"\n"


def _replace_value(content: bytes, text: bytes) -> bytes:
    m = _KEY_LINE.match(content)
    if m is None:
        raise TirWriteError(f"not a KEY = value line: {content[:60]!r}")
    old = m.group("value")
    rest = content[m.end():]
    if len(text) < len(old):
        rest = b" " * (len(old) - len(text)) + rest  # keep the comment column
    elif len(text) > len(old):
        spaces = len(rest) - len(rest.lstrip(b" "))
        take = min(len(text) - len(old), max(spaces - 1, 0))  # eat padding, keep one space
        rest = rest[take:]
    return content[:m.start("value")] + text + rest


def render(base: bytes, values: Mapping[str, float], tyre: TyreProperties, header: Sequence[str]) -> bytes:
    """The fitted file's bytes: `base` with `values` (SI, NAME -> value) in place and `header` on top."""
    lines = _split_lines(base)
    end = _dominant_end(lines)
    pending = {k.upper(): v for k, v in values.items()}
    section = None
    section_last: dict[str, int] = {}
    out: list[tuple[bytes, bytes]] = []
    for content, line_end in lines:
        stripped = content.strip()
        if stripped.startswith(b"["):
            section = stripped[1:stripped.find(b"]")].strip().upper().decode("ascii", "replace")
        m = _KEY_LINE.match(content) if stripped[:1] not in (b"$", b"!", b"[", b"{") else None
        if m and m.group("key").upper().decode() in pending:
            name = m.group("key").upper().decode()
            content = _replace_value(content, format_value(pending.pop(name) / si_factor(tyre, name)))
        out.append((content, line_end))
        if section is not None and stripped and stripped[:1] not in (b"$", b"!"):
            section_last[section] = len(out) - 1
    for name, value in sorted(pending.items(), key=lambda kv: kv[0]):
        target = _section_for(name)
        if target not in section_last:
            raise TirWriteError(f"{tyre.name} has no [{target}] section for the fitted {name}")
        at = section_last[target] + 1
        text = name.encode("ascii").ljust(25) + b"= " + format_value(value / si_factor(tyre, name))
        text += b"  $fitted by tyre fit (not in the base file)"
        out.insert(at, (text, end))
        section_last = {s: (i + 1 if i >= at else i) for s, i in section_last.items()}
        section_last[target] = at
    head = b"".join(("$ " + h).encode("ascii", "replace") + end for h in header)
    return head + b"".join(c + e for c, e in out)


def write_fitted(path: Path, base_path: Path, values: Mapping[str, float], tyre: TyreProperties,
                 header: Sequence[str], force: bool = False) -> TyreProperties:
    """Render, check the round trip, and write atomically. Returns the written file as read back."""
    path = Path(path)
    if path.exists() and not force:
        raise TirWriteError(f"{path} exists; give --force to overwrite it")
    try:
        base = Path(base_path).read_bytes()
    except OSError as err:
        raise TirWriteError(f"cannot read the base file {base_path}: {err.strerror or err}") from None
    data = render(base, values, tyre, header)
    written = parse_tir(data, path=str(path))
    for name, value in values.items():
        # exact for dimensionless names; a unit conversion ([UNITS] not SI) may cost an ulp or two
        if not math.isclose(written[name], value, rel_tol=1e-14, abs_tol=0.0):
            raise TirWriteError(f"{name} does not round-trip: wrote {value!r}, read back {written[name]!r}")
    if written.fittyp != tyre.fittyp:
        raise TirWriteError("FITTYP changed in writing (a bug): refusing to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, data, mode=0o600)  # the mode tempfile.mkstemp gave it before the shared helper
    return written
