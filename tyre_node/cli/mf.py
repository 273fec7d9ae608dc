"""`tyre mf`: evaluate the Magic Formula of a .tir file over a CSV of operating points.

Contract (outside checks rely on it): ``tyre mf --tir FILE [--use-mode N] INPUT.csv -o OUTPUT.csv``.
Without --tir it evaluates the node's default tyre (config/tyres/PacejkaBook_Defaults.tir from the
package, found in a checkout or an install by `tyre_node.resources`).
INPUT has the columns Fz,kappa,alpha,gamma,phit,Vx,P (any order; optional omega). OUTPUT has one
row per input row and MFeval's output names as columns (OUTPUT_COLUMNS). A bad CSV is a clear error
and a non-zero exit.
"""
from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from pathlib import Path
from typing import TextIO

from tyre_node.cli import UserError

HELP = "evaluate the Magic Formula of a .tir file over a CSV of operating points"

INPUT_COLUMNS = ("Fz", "kappa", "alpha", "gamma", "phit", "Vx", "P")
OPTIONAL_COLUMNS = ("omega",)
_CHUNK_ROWS = 20000

EPILOG = ("useMode digits (MFeval): hundreds 1 = limit checks on, 2 = off; tens 1 = no alpha*, "
          "2 = alpha*; units 1 = combined slip, 2 = combined + turn slip.\n"
          "example: tyre mf --tir config/tyres/PacejkaBook_Defaults.tir points.csv -o forces.csv")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        f"{HELP}.\n\n"
        "INPUT.csv needs the columns Fz,kappa,alpha,gamma,phit,Vx,P (SI units, ISO-W axes: N, -, rad,\n"
        "rad, 1/m, m/s, Pa) in any order, plus optionally omega (rad/s). P = 0 means the file's\n"
        "INFLPRES; omega missing or 0 means omega = (1 + kappa) Vx / Re, as MFeval does.\n"
        "OUTPUT.csv gets one row per input row with MFeval's outputs:\n"
        "  Fx,Fy,Fz,Mx,My,Mz,kappa,alpha,gamma,phit,Vx,P,Re,rho,2a,t,mux,muy,omega,Rl,2b,Mzr,\n"
        "  Cx,Cy,Cz,Kya,sigmax,sigmay,Kxk\n"
        "Use '-' for stdin / stdout.")
    parser.add_argument("--tir", metavar="FILE",
                        help="tyre property file (.tir); default: the node's default tyre, "
                             "PacejkaBook_Defaults.tir (205/60R15, MF 6.1) from the package's config/")
    parser.add_argument("--use-mode", type=int, default=111, metavar="N",
                        help="MFeval useMode, 3 digits (default 111: combined slip, limit checks on)")
    parser.add_argument("input", metavar="INPUT.csv", help="operating points (or '-' for stdin)")
    parser.add_argument("-o", "--output", required=True, metavar="OUTPUT.csv",
                        help="where to write the results (or '-' for stdout)")


def run(args: argparse.Namespace) -> int:
    from tyre_node.physics.mf import OUTPUT_COLUMNS, MagicFormula
    from tyre_node.physics.tir import read_tir
    from tyre_node.resources import default_tir_path

    try:
        model = MagicFormula(read_tir(args.tir or default_tir_path()), args.use_mode)
        columns = read_points(args.input)
    except (OSError, ValueError) as exc:  # e.g. a TirError, an invalid use mode
        raise UserError(str(exc)) from None
    results = _evaluate(model, columns, len(columns["Fz"]))
    try:
        _write(args.output, OUTPUT_COLUMNS, results)
    except OSError as exc:
        raise UserError(f"cannot write {args.output}: {exc.strerror or exc}") from None
    return 0


def read_points(source: str) -> dict[str, list[float]]:
    """Parse and validate the input CSV -> column name -> values; UserError says what is wrong."""
    text = _read_text(source)
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise UserError(f"{source}: empty file (expected a header {','.join(INPUT_COLUMNS)})") from None
    except csv.Error as exc:
        raise UserError(f"{source}: line 1: {exc}") from None
    names = [h.strip() for h in header]
    missing = [c for c in INPUT_COLUMNS if c not in names]
    if missing:
        raise UserError(f"{source}: missing column(s) {', '.join(missing)}; "
                            f"need {','.join(INPUT_COLUMNS)} (optional omega), got {','.join(names) or '(none)'}")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise UserError(f"{source}: duplicate column(s) {', '.join(duplicates)}")
    unknown = [n for n in names if n not in INPUT_COLUMNS + OPTIONAL_COLUMNS]
    if unknown:
        print(f"tyre mf: warning: ignoring unknown column(s) {', '.join(unknown)}", file=sys.stderr)
    wanted = [c for c in INPUT_COLUMNS + OPTIONAL_COLUMNS if c in names]
    index = {c: names.index(c) for c in wanted}
    columns: dict[str, list[float]] = {c: [] for c in wanted}
    try:
        for row in reader:
            line = reader.line_num
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(names):
                raise UserError(f"{source}: line {line}: {len(row)} fields, header has {len(names)}")
            for name, i in index.items():
                columns[name].append(_number(source, line, name, row[i]))
    except csv.Error as exc:
        raise UserError(f"{source}: line {reader.line_num}: {exc}") from None
    return columns


def _number(source: str, line: int, column: str, cell: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise UserError(f"{source}: line {line}: column {column}: {cell.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise UserError(f"{source}: line {line}: column {column}: {cell.strip()!r} is not finite")
    return value


def _read_text(source: str) -> str:
    if source == "-":
        return sys.stdin.read()
    data = Path(source).read_bytes()
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise UserError(f"{source}: not a UTF-8 text file") from None


def _evaluate(model, columns: dict[str, list[float]], n_rows: int):
    import numpy as np
    from tqdm import tqdm

    arrays = {c: np.asarray(v, dtype=float) for c, v in columns.items()}
    pieces = []
    with tqdm(total=n_rows, unit="pt", desc="tyre mf", disable=None, file=sys.stderr) as bar:
        for start in range(0, n_rows, _CHUNK_ROWS):
            part = {c: a[start:start + _CHUNK_ROWS] for c, a in arrays.items()}
            r = model.evaluate(part["Fz"], part["kappa"], part["alpha"], part["gamma"], part["phit"],
                               part["Vx"], part["P"], part.get("omega"))
            pieces.append(np.stack([np.asarray(v, dtype=float) for v in r[:-1]], axis=1))
            bar.update(len(part["Fz"]))
    from tyre_node.physics.mf import OUTPUT_COLUMNS
    return np.concatenate(pieces) if pieces else np.empty((0, len(OUTPUT_COLUMNS)))


def _write(target: str, header, table) -> None:
    stream: TextIO
    if target == "-":
        _write_rows(sys.stdout, header, table)
        return
    with open(target, "w", newline="") as stream:
        _write_rows(stream, header, table)


def _write_rows(stream: TextIO, header, table) -> None:
    writer = csv.writer(stream, lineterminator="\n")
    writer.writerow(header)
    for row in table:
        writer.writerow(["%.17g" % v for v in row])
