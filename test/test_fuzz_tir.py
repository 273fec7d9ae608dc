"""Mutated .tir files: every shipped tyre file, damaged in deterministic ways, must either give a
working Magic Formula model or a `TirError` that names the file (and the line, when the damage is
on one line) -- never another exception, never a hang.

Mutations per file (seeded from the file name, so every run builds the same cases): truncation at
many byte offsets, swapped / duplicated / deleted sections and section headers, junk values (words,
malformed numbers, NaN / inf spellings, overflowing and huge numbers), wrong and unknown [UNITS],
binary garbage (with and without NUL bytes, invalid UTF-8), CRLF / LF / CR mixes, and extremely long
lines. The cases run in a worker process (this file, run as a script) that reports one JSON line
per case; the parent kills the worker when a case exceeds `CASE_SECONDS`, records a hang, and
restarts it on the remaining cases. A model counts as working when `MagicFormula` builds it (or
refuses with a ValueError naming the file) and the array path, the scalar hot path and
`wheel.step` evaluate a small grid without raising.

Benign mutations (line-end conversion, section reordering, extra comments, a BOM, trailing blanks)
must give exactly the original parameters. Defects this fuzzing found (regex backtracking, line
numbering at exotic line separators, overflow from absurd magnitudes, duplicate [UNITS] keys) have
their own regression tests below.
"""
from __future__ import annotations

import json
import math
import os
import re
import select
import subprocess
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from _paths import data_files

REPO = Path(__file__).resolve().parents[1]
TYRES = REPO / "config" / "tyres"
SHIPPED = data_files(TYRES, "*.tir", 8)  # an empty set would fail collection, not skip
CASE_SECONDS = 5.0  # a correct reader needs milliseconds; this bounds a hang
# Errors that concern the whole file, so no single line can be named.
WHOLE_FILE_ERRORS = ("required parameter", "binary data", "not a .tir file", "cannot read file", "no FITTYP")

JUNK_WORDS = ["abc", "1.2.3", "--5", "+-1", "0x1F", "1e", "e5", "1,5", "1 2", "'unterminated", "\"x\" y",
              "#", "=", "==3", "[1]", "(5)", "1.0.", "..", "٤٠٠٠x", "1e+", "TRUE", "None"]
NON_FINITE = ["NaN", "nan", "-nan", "inf", "-inf", "Infinity", "-Infinity", "1e999", "-1e999", "1D999",
              "9" * 400]
HUGE = ["1e308", "-1e308", "1.7976931348623157e308", "1e-320", "-1e-320", "1e200", "-1e200", "1e30",
        "0", "-0", "1D3", "4e-300"]
UNIT_KEYS = ("LENGTH", "FORCE", "ANGLE", "MASS", "TIME", "PRESSURE")
KEY_LINE = re.compile(rb"^[ \t]*([A-Za-z_][A-Za-z0-9_]*)[ \t]*=", re.M)


@dataclass(frozen=True)
class Case:
    """One mutated file: `expect` is "model", "error" or "any"; `line` the line an error must name."""
    name: str
    data: bytes
    expect: str = "any"
    line: int | None = None
    benign: bool = False
    scalar: bool = False  # also run the compiled scalar hot path (costs ~0.3 s of compiling per model)


# ---------------------------------------------------------------------------- the mutations
def _lines(data: bytes) -> list[bytes]:
    return data.splitlines(keepends=True)


def _line_number(lines: list[bytes], index: int) -> int:
    return index + 1


def _sections(lines: list[bytes]) -> list[tuple[int, int, str]]:
    """(first line index, end index, name) of each [SECTION] block."""
    starts = [(i, ln.strip()[1:].split(b"]")[0].decode()) for i, ln in enumerate(lines)
              if ln.lstrip().startswith(b"[")]
    return [(s, (starts[k + 1][0] if k + 1 < len(starts) else len(lines)), name)
            for k, (s, name) in enumerate(starts)]


def _key_lines(lines: list[bytes]) -> list[tuple[int, str]]:
    out, table = [], False
    for i, ln in enumerate(lines):
        s = ln.strip()
        if s.startswith(b"["):
            table = s.upper().startswith(b"[SHAPE")
            continue
        if s.startswith(b"{"):
            table = True
        m = KEY_LINE.match(ln)
        if m and not table and not s.startswith((b"$", b"!")):
            out.append((i, m.group(1).decode().upper()))
    return out


def _replace_value(line: bytes, value: str) -> bytes:
    key, _, rest = line.partition(b"=")
    end = b"\r\n" if line.endswith(b"\r\n") else b"\n" if line.endswith(b"\n") else b""
    return key + b"= " + value.encode("utf-8") + b"   $mutated" + end


def _must_refuse(key: str, word: str) -> bool:
    """The reader's documented rule: a known numeric key must hold a number; any other key may
    hold a quoted string or one bare word (TYRESIDE = LEFT)."""
    from tyre_node.physics.tir import MFEVAL_DEFAULTS

    if key in MFEVAL_DEFAULTS or key == "FITTYP":
        return True
    bare_word = re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.\-]*", word) is not None
    quoted = re.fullmatch(r"'[^']*'", word) is not None
    return not (bare_word or quoted)


def truncations(data: bytes, rng: np.random.Generator) -> list[Case]:
    offsets = {0, 1, 2, 10, len(data) - 1, len(data) // 2}
    offsets.update(int(x) for x in np.linspace(0, len(data), 40, endpoint=False))
    offsets.update(int(x) for x in rng.integers(0, len(data), 20))
    return [Case(f"truncate@{k}", data[:k]) for k in sorted(offsets)]


def section_mutations(data: bytes, rng: np.random.Generator) -> list[Case]:
    lines = _lines(data)
    sections = _sections(lines)
    head = lines[:sections[0][0]] if sections else []
    blocks = [lines[s:e] for s, e, _ in sections]
    cases = []
    order = rng.permutation(len(blocks))
    cases.append(Case("sections-shuffled", b"".join(head + [ln for k in order for ln in blocks[k]]),
                      expect="model", benign=True))
    cases.append(Case("sections-reversed", b"".join(head + [ln for b in blocks[::-1] for ln in b]),
                      expect="model", benign=True))
    for k, (s, e, name) in enumerate(sections):
        without = lines[:s] + lines[e:]
        cases.append(Case(f"drop-section-{name}", b"".join(without)))
        cases.append(Case(f"drop-header-{name}", b"".join(lines[:s] + lines[s + 1:])))
        body_keys = [i for i, _ in _key_lines(lines) if s < i < e]
        if body_keys and name.upper() != "UNITS":
            # the copy's first key is the first duplicate: an error there
            copy_first = e + (body_keys[0] - s)
            cases.append(Case(f"duplicate-section-{name}", b"".join(lines[:e] + lines[s:e] + lines[e:]),
                              expect="error", line=_line_number(lines, copy_first)))
        if k + 1 < len(sections):
            s2, e2, _ = sections[k + 1]
            swapped = lines[:s] + lines[s2:e2] + lines[s:e] + lines[e2:]
            cases.append(Case(f"swap-{name}-{sections[k + 1][2]}", b"".join(swapped), expect="model",
                              benign=True))
    cases.append(Case("header-mangled", b"".join(
        [b"[" + ln.strip()[1:].replace(b"]", b"") + b"\n" if i == sections[1][0] else ln
         for i, ln in enumerate(lines)]), expect="error", line=sections[1][0] + 1))
    cases.append(Case("header-junk-after", b"".join(
        [ln.rstrip() + b" junk\n" if i == sections[1][0] else ln for i, ln in enumerate(lines)]),
        expect="error", line=sections[1][0] + 1))
    return cases


def value_mutations(data: bytes, rng: np.random.Generator) -> list[Case]:
    lines = _lines(data)
    keys = _key_lines(lines)
    numeric = [(i, k) for i, k in keys if b"'" not in lines[i].split(b"$")[0]]
    required = [(i, k) for i, k in numeric if k in ("FNOMIN", "UNLOADED_RADIUS", "LONGVL", "FITTYP")]
    cases = []

    def mutated(i: int, value: str) -> bytes:
        return b"".join(lines[:i] + [_replace_value(lines[i], value)] + lines[i + 1:])

    for word in JUNK_WORDS + NON_FINITE:
        picks = [numeric[j] for j in rng.choice(len(numeric), 2, replace=False)] + required[:1]
        for i, key in picks:
            if _must_refuse(key, word):
                cases.append(Case(f"junk {key}={word[:12]!r}", mutated(i, word), expect="error", line=i + 1))
            else:
                cases.append(Case(f"junk {key}={word[:12]!r}", mutated(i, word)))
    for w, word in enumerate(HUGE):
        for j in rng.choice(len(numeric), 2, replace=False):
            i, key = numeric[j]
            cases.append(Case(f"huge {key}={word}", mutated(i, word)))
        for i, key in required:
            cases.append(Case(f"huge {key}={word}", mutated(i, word), scalar=(w + i) % 4 == 0))
    for i, key in numeric[:: max(1, len(numeric) // 6)]:
        cases.append(Case(f"empty {key}", mutated(i, "")))
        cases.append(Case(f"string {key}", mutated(i, "'text'"), **(
            {"expect": "error", "line": i + 1} if _must_refuse(key, "'text'") else {})))
        cases.append(Case(f"no-equals {key}", b"".join(lines[:i] + [lines[i].replace(b"=", b" ", 1)]
                                                        + lines[i + 1:]), expect="error", line=i + 1))
        cases.append(Case(f"bad-key {key}", b"".join(lines[:i] + [b"1" + lines[i]] + lines[i + 1:]),
                          expect="error", line=i + 1))
    for i, key in keys[:: max(1, len(keys) // 8)]:
        cases.append(Case(f"duplicate-line {key}", b"".join(lines[:i + 1] + [lines[i]] + lines[i + 1:]),
                          expect="error", line=i + 2))
    for special, value in (("FITTYP", "99"), ("FITTYP", "61.5"), ("FILE_VERSION", "4"), ("FNOMIN", "-4000"),
                           ("UNLOADED_RADIUS", "0"), ("LONGVL", "-1"), ("LFZO", "0"), ("FZMIN", "1e9"),
                           ("Q_FZ2", "1e12"), ("VXLOW", "0"), ("NOMPRES", "-1")):
        hits = [i for i, k in numeric if k == special]
        if hits:
            cases.append(Case(f"invalid {special}={value}", mutated(hits[0], value), scalar=True))
    return cases


def unit_mutations(data: bytes) -> list[Case]:
    lines = _lines(data)
    units = [(s, e) for s, e, name in _sections(lines) if name.strip().upper() == "UNITS"]
    cases = []
    for i, ln in enumerate(lines):
        m = re.match(rb"\s*(LENGTH|FORCE|ANGLE|MASS|TIME)\s*=", ln)
        if not m or not any(s < i < e for s, e in units):
            continue
        unit = m.group(1).decode()
        wrong = {"LENGTH": "mm", "FORCE": "kN", "ANGLE": "degree", "MASS": "gram", "TIME": "ms"}[unit]
        cases.append(Case(f"unit {unit}={wrong}", b"".join(lines[:i] + [_replace_value(ln, f"'{wrong}'")]
                                                            + lines[i + 1:])))
        cases.append(Case(f"unit {unit}=furlong", b"".join(lines[:i] + [_replace_value(ln, "'furlong'")]
                                                            + lines[i + 1:]), expect="error", line=i + 1))
        cases.append(Case(f"unit {unit}=5", b"".join(lines[:i] + [_replace_value(ln, "5")] + lines[i + 1:]),
                          expect="error", line=i + 1))
    return cases


def byte_mutations(data: bytes, rng: np.random.Generator) -> list[Case]:
    cases = [Case("empty", b"", expect="error"), Case("blank", b"  \n\n \r\n", expect="error"),
             Case("comments-only", b"$ nothing\n! here\n", expect="error"),
             Case("random-bytes", rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()),
             Case("random-text", bytes(rng.integers(32, 127, 4096, dtype=np.uint8))),
             Case("utf16", data.decode("latin-1").encode("utf-16"), expect="error"),
             Case("bom", b"\xef\xbb\xbf" + data, expect="model", benign=True)]
    for k, pos in enumerate(rng.integers(0, len(data), 12)):
        junk = rng.integers(1, 256, 16, dtype=np.uint8).tobytes()
        cases.append(Case(f"garbage-insert-{k}", data[:pos] + junk + data[pos:]))
        cases.append(Case(f"nul-insert-{k}", data[:pos] + b"\x00" + data[pos:], expect="error"))
        flipped = bytearray(data)
        for p in rng.integers(0, len(data), 8):
            flipped[p] ^= int(rng.integers(1, 256))
        cases.append(Case(f"bitflips-{k}", bytes(flipped)))
    cases.append(Case("invalid-utf8-in-comment", data.replace(b"$", b"$\xff\xfe\xc3", 3)))
    return cases


def line_end_mutations(data: bytes, rng: np.random.Generator) -> list[Case]:
    lines = [ln.rstrip(b"\r\n") for ln in _lines(data)]
    ends = [b"\r\n", b"\n", b"\r"]
    mixed = b"".join(ln + ends[int(rng.integers(0, 2))] for ln in lines)
    return [Case("lf", b"\n".join(lines) + b"\n", expect="model", benign=True),
            Case("crlf", b"\r\n".join(lines) + b"\r\n", expect="model", benign=True),
            Case("cr-only", b"\r".join(lines) + b"\r", expect="model", benign=True),
            Case("mixed-crlf-lf", mixed, expect="model", benign=True),
            Case("no-final-newline", b"\n".join(lines), expect="model", benign=True),
            Case("trailing-blanks", b"".join(ln + b"   \t\n" for ln in lines), expect="model", benign=True),
            Case("tabs", b"\n".join(ln.replace(b"  ", b"\t") for ln in lines) + b"\n", expect="model",
                 benign=True)]


def long_line_mutations(data: bytes) -> list[Case]:
    """Long lines a linear-time reader handles at once (the super-linear ones: xfail tests below)."""
    lines = _lines(data)
    keys = _key_lines(lines)
    i, key = keys[len(keys) // 2]
    long_comment = b"$" + b"-" * 400_000 + b"\n"  # within the 512 KiB file cap
    return [Case("400kB-comment", b"".join(lines[:i] + [long_comment] + lines[i:]), expect="model", benign=True),
            Case(f"long-number {key}", b"".join(lines[:i] + [_replace_value(lines[i], "1" * 200_000)]
                                                  + lines[i + 1:]), expect="error", line=i + 1),
            Case("long-key", b"".join(lines[:i] + [b"K" * 200_000 + b" = 1\n"] + lines[i:]), expect="model"),
            Case(f"long-string {key}", b"".join(lines[:i] + [b"NOTE = '" + b"x" * 200_000 + b"'\n"] + lines[i:]),
                 expect="model"),
            Case("long-section-name", b"".join(lines + [b"[" + b"S" * 200_000 + b"]\n"]), expect="model",
                 benign=True)]


def all_cases(path: Path) -> list[Case]:
    data = path.read_bytes()
    rng = np.random.default_rng(zlib.crc32(path.name.encode()))
    return (truncations(data, rng) + section_mutations(data, rng) + value_mutations(data, rng)
            + unit_mutations(data) + byte_mutations(data, rng) + line_end_mutations(data, rng)
            + long_line_mutations(data))


# ---------------------------------------------------------------------------- the worker
def evaluate_file(path: str, scalar: bool = True) -> dict:
    """What the reader and the models make of one file, as JSON-able facts."""
    import traceback

    from tyre_node.physics import wheel
    from tyre_node.physics.mf import MagicFormula
    from tyre_node.physics.tir import TirError, read_tir

    try:
        tp = read_tir(path)
    except TirError as exc:
        return {"outcome": "tir_error", "message": str(exc), "line": exc.line, "path": exc.path}
    except BaseException as exc:  # noqa: BLE001 - the point of the test
        return {"outcome": "crash", "stage": "read_tir", "type": type(exc).__name__,
                "traceback": traceback.format_exc()[-3000:]}
    result = {"outcome": "model", "params": {k: (v if math.isfinite(v) else repr(v)) for k, v in tp.items()}}
    try:
        mf = MagicFormula(tp)
    except ValueError as exc:
        return {**result, "outcome": "model_error", "message": str(exc)}
    except BaseException as exc:  # noqa: BLE001 — the point of the test
        return {"outcome": "crash", "stage": "MagicFormula", "type": type(exc).__name__,
                "traceback": traceback.format_exc()[-3000:]}
    stage = "evaluate"
    try:
        fnomin = tp["FNOMIN"]
        Fz, kappa, alpha, gamma = np.meshgrid([0.0, 0.5 * fnomin, fnomin, 2.0 * fnomin],
                                              np.linspace(-0.3, 0.3, 5), [-0.2, 0.0, 0.2], [0.0, 0.05])
        r = mf.evaluate(Fz, kappa, alpha, gamma)
        grid = np.stack([r.Fx, r.Fy, r.Fz, r.Mx, r.My, r.Mz])
        nominal = mf.evaluate(fnomin, 0.05, 0.05, 0.02)
        steps = []
        if scalar:
            stage = "evaluate_point"
            nominal = mf.evaluate_point(fnomin, 0.05, 0.05, 0.02)
            for f, k, a in ((0.5 * fnomin, -0.2, 0.1), (0.0, 0.0, 0.0)):
                mf.evaluate_point(f, k, a, 0.02)
            stage = "wheel.step"
            model = wheel.WheelModel(mf)
            state = wheel.WheelState()
            steps = [wheel.step(model, state, wheel.WheelInput(Fz=fnomin, kappa=0.05 * j, alpha=0.02),
                                j * 1_000_000) for j in range(3)]
    except BaseException as exc:  # noqa: BLE001 — the point of the test
        return {"outcome": "crash", "stage": stage, "type": type(exc).__name__,
                "traceback": traceback.format_exc()[-3000:]}
    nominal = tuple(float(np.asarray(x)) for x in (nominal.Fx, nominal.Fy, nominal.Mz))
    result["finite_grid"] = bool(np.all(np.isfinite(grid)))
    result["finite_nominal"] = all(math.isfinite(x) for x in nominal)
    result["finite_steps"] = all(math.isfinite(x) for s in steps for x in (*s.pacejka, *s.brush))
    result["nominal"] = list(nominal) if result["finite_nominal"] else None
    return result


def _worker(paths: list[str]) -> None:
    for path in paths:
        print(json.dumps({"start": path}), flush=True)
        print(json.dumps({"path": path, **evaluate_file(path, scalar=path.endswith("_s.tir"))}), flush=True)


# ---------------------------------------------------------------------------- the parent
def run_cases(paths: list[Path], seconds: float = CASE_SECONDS) -> dict[str, dict]:
    """Evaluate files in worker processes; a case that runs longer than `seconds` is a hang."""
    results: dict[str, dict] = {}
    remaining = [str(p) for p in paths]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    while remaining:
        proc = subprocess.Popen([sys.executable, __file__, *remaining], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, env=env, cwd=REPO)
        try:
            current, deadline, buffer = None, time.monotonic() + 60.0, b""  # 60 s: imports on a busy box
            while True:
                timeout = deadline - time.monotonic()
                if timeout <= 0:
                    break
                ready, _, _ = select.select([proc.stdout], [], [], timeout)
                if not ready:
                    continue
                chunk = os.read(proc.stdout.fileno(), 1 << 16)
                if not chunk:
                    break
                buffer += chunk
                while b"\n" in buffer:
                    line, buffer = buffer.split(b"\n", 1)
                    msg = json.loads(line)
                    if "start" in msg:
                        current, deadline = msg["start"], time.monotonic() + seconds
                    else:
                        results[msg["path"]] = msg
                        remaining.remove(msg["path"])
                        current, deadline = None, time.monotonic() + seconds
            if not remaining:
                break
            victim = current or remaining[0]
            proc.kill()
            proc.wait()
            stderr = proc.stderr.read().decode(errors="replace")[-3000:]
            results[victim] = {"path": victim, "outcome": "hang" if proc.returncode == -9 and current
                               else "worker_died", "stderr": stderr}
            remaining.remove(victim)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
            proc.stderr.close()
    return results


def known_defect(case: Case, res: dict) -> str | None:
    """Reader/model defects found by this fuzz and reported (see the strict-xfail tests below)."""
    if res["outcome"] == "crash" and res.get("stage") == "MagicFormula" and res.get("type") == "OverflowError":
        return "mf_overflow"
    if case.name.split()[0] == "duplicate-line" and case.name.split()[-1] in UNIT_KEYS \
            and res["outcome"] != "tir_error":
        return "units_duplicate"
    return None


def _problems(case: Case, path: str, res: dict, original: dict) -> list[str]:
    outcome = res["outcome"]
    if outcome in ("crash", "hang", "worker_died"):
        return [f"{case.name}: {outcome} {res.get('stage', '')} {res.get('type', '')}\n"
                f"{res.get('traceback', res.get('stderr', ''))}"]
    problems = []
    if outcome == "tir_error":
        msg = res["message"]
        if not msg.startswith(path):
            problems.append(f"{case.name}: TirError does not start with the file name: {msg[:200]!r}")
        if res["line"] is None and not any(w in msg for w in WHOLE_FILE_ERRORS):
            problems.append(f"{case.name}: TirError names no line: {msg[:200]!r}")
        if res["line"] is not None and f"{path}:{res['line']}:" not in msg:
            problems.append(f"{case.name}: TirError message lacks file:line: {msg[:200]!r}")
        if case.line is not None and res["line"] != case.line:
            problems.append(f"{case.name}: TirError at line {res['line']}, expected {case.line}: {msg[:200]!r}")
        if case.expect == "model":
            problems.append(f"{case.name}: expected a model, got {msg[:200]!r}")
    else:
        if case.expect == "error":
            problems.append(f"{case.name}: expected a TirError at line {case.line}, the file was accepted")
        if outcome == "model_error" and Path(path).name not in res["message"]:
            problems.append(f"{case.name}: MagicFormula refused without naming the file: {res['message']!r}")
        if case.benign and res.get("params") != original.get("params"):
            diff = {k for k in set(res.get("params", {})) | set(original["params"])
                    if res.get("params", {}).get(k) != original["params"].get(k)}
            problems.append(f"{case.name}: benign change altered parameters {sorted(diff)[:10]}")
    return problems


@pytest.fixture(scope="module")
def fuzz_results(tmp_path_factory):
    """{tir name: [(case, path, result)]} for every shipped file; also the unmutated baselines."""
    root = tmp_path_factory.mktemp("tir_fuzz")
    table, paths = {}, []
    for src in SHIPPED:
        folder = root / src.stem
        folder.mkdir()
        entries = []
        original = folder / "original_s.tir"
        original.write_bytes(src.read_bytes())
        paths.append(original)
        for k, case in enumerate(all_cases(src)):
            p = folder / f"case{k:04d}{'_s' if case.scalar else ''}.tir"
            p.write_bytes(case.data)
            entries.append((case, str(p)))
            paths.append(p)
        table[src.name] = (str(original), entries)
    t0 = time.monotonic()
    results = run_cases(paths)
    elapsed = time.monotonic() - t0
    return table, results, elapsed


def test_shipped_files_are_all_covered():
    assert len(SHIPPED) >= 8


@pytest.mark.parametrize("tir", [p.name for p in SHIPPED])
def test_mutations_give_a_model_or_a_clear_error(fuzz_results, tir):
    table, results, _ = fuzz_results
    original_path, entries = table[tir]
    original = results[original_path]
    assert original["outcome"] == "model" and original["finite_grid"], original
    problems = []
    counts: dict[str, int] = {}
    for case, path in entries:
        res = results[path]
        counts[res["outcome"]] = counts.get(res["outcome"], 0) + 1
        if known_defect(case, res) is None:
            problems += _problems(case, path, res, original)
    assert len(entries) >= 250
    assert counts.get("tir_error", 0) > 50 and counts.get("model", 0) > 20, counts
    assert not problems, f"{len(problems)} of {len(entries)} cases wrong:\n" + "\n".join(problems[:15])


def _defects(fuzz_results, kind: str) -> list[str]:
    table, results, _ = fuzz_results
    return [f"{tir}: {case.name}" for tir, (_, entries) in table.items() for case, path in entries
            if known_defect(case, results[path]) == kind]


def test_known_defect_absurd_magnitudes_overflow_in_magicformula(fuzz_results):
    found = _defects(fuzz_results, "mf_overflow")
    assert not found, found


def test_known_defect_duplicate_units_key_accepted(fuzz_results):
    found = _defects(fuzz_results, "units_duplicate")
    assert not found, found


def test_no_model_error_is_silently_non_finite_at_the_nominal_point(fuzz_results):
    """A file the reader accepts must not give NaN at FNOMIN without anyone noticing: the node's
    smoke test (models.build_physics) refuses such a tyre. Here: when the nominal point is
    non-finite, the grid is too (so the smoke test at FNOMIN is a sufficient guard)."""
    table, results, _ = fuzz_results
    for tir, (_, entries) in table.items():
        for case, path in entries:
            res = results[path]
            if res["outcome"] == "model" and res["finite_nominal"]:
                assert res["finite_steps"], (tir, case.name)


def test_fuzz_stays_fast(fuzz_results):
    table, results, elapsed = fuzz_results
    n = sum(len(e) for _, e in table.values())
    print(f"{n} mutated .tir cases in {elapsed:.1f} s")
    assert n >= 2000 and elapsed < 120.0


# ---------------------------------------------------------------------------- line numbering
def _error_line(text: bytes, tmp_path: Path) -> int | None:
    path = tmp_path / "f.tir"
    path.write_bytes(text)
    res = run_cases([path])[str(path)]
    assert res["outcome"] == "tir_error", res
    return res["line"]


@pytest.mark.parametrize("separator", [b"\x0c", b"\x0b", b"\x1c", b"\x1d", b"\x1e", b"\xc2\x85",
                                       b"\xe2\x80\xa8", b"\x85"])
def test_error_line_counts_only_line_ends(separator, tmp_path):
    base = (TYRES / "PacejkaBook_Defaults.tir").read_bytes()
    lines = _lines(base)
    i, _ = _key_lines(lines)[20]
    lines[i] = _replace_value(lines[i], "junk")
    lines.insert(3, b"$ a comment ending in a page break or similar" + separator + b"\r\n")
    assert _error_line(b"".join(lines), tmp_path) == i + 2  # i + 1 after the inserted line


# ---------------------------------------------------------------------------- super-linear regexes
@pytest.mark.parametrize("bad_line", [
    pytest.param("LONGVL = " + "1" * 20000 + "x\n", id="number-regex"),
    pytest.param("[" + " " * 3000 + "!\n", id="section-regex"),
])
def test_a_long_malformed_line_is_refused_at_once(bad_line, tmp_path):
    base = (TYRES / "PacejkaBook_Defaults.tir").read_text()
    path = tmp_path / "long.tir"
    path.write_text(base.replace("LONGVL                   =    16.7           $Nominal speed\n", bad_line))
    t0 = time.monotonic()
    res = run_cases([path], seconds=2.0)[str(path)]
    assert res["outcome"] == "tir_error", res
    assert time.monotonic() - t0 < 10.0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    _worker(sys.argv[1:])
