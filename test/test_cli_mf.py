"""`tyre mf` end to end: the real console script on real CSV files."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tyre_node.physics.mf import OUTPUT_COLUMNS

from _paths import MFEVAL, REPO, TYRES

ROOT = REPO
TYRE = TYRES / "MagicFormula61_Paramerters.tir"
REFERENCE = MFEVAL / "MagicFormula61_Paramerters__grid__um211.csv"
TYRE_BIN = Path(sys.executable).with_name("tyre")
INPUT_HEADER = "Fz,kappa,alpha,gamma,phit,Vx,P"


def _tyre(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    command = [str(TYRE_BIN)] if TYRE_BIN.exists() else [sys.executable, "-m", "tyre_node.cli.main"]
    return subprocess.run([*command, *args], input=stdin, capture_output=True, text=True, timeout=60, cwd=ROOT)


def _read(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(v) for v in r] for r in rows[1:]])


def test_reproduces_mfeval_through_csv(tmp_path):
    with REFERENCE.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    points = tmp_path / "points.csv"
    with points.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["P", "Vx", "phit", "gamma", "alpha", "kappa", "Fz"])  # column order is free
        for r in rows:
            w.writerow([r[k] for k in ("in_P", "in_Vx", "in_phit", "in_gamma", "in_alpha", "in_kappa", "in_Fz")])
    out = tmp_path / "out.csv"
    done = _tyre("mf", "--tir", str(TYRE), "--use-mode", "211", str(points), "-o", str(out))
    assert done.returncode == 0, done.stderr
    header, table = _read(out)
    assert header == OUTPUT_COLUMNS
    assert table.shape == (len(rows), len(OUTPUT_COLUMNS))
    for j, column in enumerate(OUTPUT_COLUMNS):
        ref = np.array([float(r[column]) for r in rows])
        np.testing.assert_allclose(table[:, j], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max() + 1e-300,
                                   err_msg=column)


def test_default_use_mode_is_111_and_stdin_stdout():
    done = _tyre("mf", "--tir", str(TYRE), "-", "-o", "-",
                 stdin=f"{INPUT_HEADER},omega\n6752,0.05,0.02,0.01,0,16.6,0,0\n6752,0,2.0,0,0,16.6,0,0\n")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines[0] == ",".join(OUTPUT_COLUMNS) and len(lines) == 3
    alpha = float(lines[2].split(",")[OUTPUT_COLUMNS.index("alpha")])
    fy = float(lines[2].split(",")[OUTPUT_COLUMNS.index("Fy")])
    p = float(lines[1].split(",")[OUTPUT_COLUMNS.index("P")])
    assert alpha == 2.0 and p == 260000.0  # alpha reported as given; P = 0 -> INFLPRES
    clipped = _tyre("mf", "--tir", str(TYRE), "-", "-o", "-", stdin=f"{INPUT_HEADER}\n6752,0,0.96,0,0,16.6,0\n")
    assert float(clipped.stdout.splitlines()[1].split(",")[1]) == fy  # limit checks on by default


@pytest.mark.parametrize("content, message", [
    ("", "empty file"),
    ("Fz,kappa,alpha\n1,2,3\n", "missing column(s) gamma, phit, Vx, P"),
    (f"{INPUT_HEADER}\n4000,abc,0,0,0,16,0\n", "line 2: column kappa: 'abc' is not a number"),
    (f"{INPUT_HEADER}\n4000,nan,0,0,0,16,0\n", "line 2: column kappa: 'nan' is not finite"),
    (f"{INPUT_HEADER}\n4000,0,0,0,0,16\n", "line 2: 6 fields, header has 7"),
    (f"{INPUT_HEADER},Fz\n4000,0,0,0,0,16,0,1\n", "duplicate column(s) Fz"),
])
def test_bad_csv_is_a_clear_error(tmp_path, content, message):
    bad = tmp_path / "bad.csv"
    bad.write_text(content)
    done = _tyre("mf", "--tir", str(TYRE), str(bad), "-o", str(tmp_path / "out.csv"))
    assert done.returncode == 2
    assert message in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "out.csv").exists()


def test_bad_tir_and_use_mode(tmp_path):
    points = tmp_path / "p.csv"
    points.write_text(f"{INPUT_HEADER}\n4000,0,0,0,0,16,0\n")
    broken = tmp_path / "broken.tir"
    broken.write_text("[MODEL]\nFITTYP = 61\nLONGVL = fast\n")
    for args, message in ((["--tir", str(broken)], "broken.tir:3: LONGVL: the value is not a number: 'fast'"),
                          (["--tir", str(tmp_path / "none.tir")], "none.tir: cannot read:"),
                          (["--tir", str(TYRE), "--use-mode", "131"], "invalid use_mode 131")):
        done = _tyre("mf", *args, str(points), "-o", str(tmp_path / "o.csv"))
        assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_unknown_columns_warned_and_header_only_input(tmp_path):
    points = tmp_path / "p.csv"
    points.write_text(f"{INPUT_HEADER},note\n4000,0,0,0,0,16,0,x\n")
    done = _tyre("mf", "--tir", str(TYRE), str(points), "-o", "-")
    assert done.returncode == 0 and "ignoring unknown column(s) note" in done.stderr
    points.write_text(f"{INPUT_HEADER}\n")
    done = _tyre("mf", "--tir", str(TYRE), str(points), "-o", "-")
    assert done.returncode == 0 and done.stdout.strip() == ",".join(OUTPUT_COLUMNS)


def test_help():
    done = _tyre("mf", "--help")
    assert done.returncode == 0
    assert "--tir FILE" in done.stdout and "--use-mode N" in done.stdout
    assert "Fz,kappa,alpha,gamma,phit,Vx,P" in done.stdout
