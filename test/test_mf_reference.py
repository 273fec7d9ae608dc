"""Magic Formula against the MFeval 4.0 oracle (test/data/mfeval): every row, every output.

Tolerance: |ours - ref| <= 1e-6 * max(|ref|, 1e-3 * scale), with scale FNOMIN for forces and
stiffness-like outputs (N, N/m, N/rad), FNOMIN*R0 for moments, R0 for lengths, 1 for the
dimensionless ones (slips, angles, friction coefficients) and for omega (rad/s) and P (Pa, where
|ref| dominates anyway).
Looser, stated: the loaded radius Rl and deflection rho of MF 6.2 and MF 5.2, which MFeval finds
with fminsearch (TolX = 1e-6): |error| <= 2e-6 * R0 for Rl and rho, and the stiffness Cz = Fz/rho
within 2e-4 relative. For those, `test_loaded_radius_solves_the_mf62_equation` checks that our Rl
is the exact root instead.
instKya is not compared: MFeval computes it as a finite difference between consecutive rows of one
call, not a property of one operating point.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from tyre_node.physics.mf import OUTPUT_COLUMNS, MagicFormula
from tyre_node.physics.mf.radius import fz62
from tyre_node.physics.tir import read_tir

from _paths import MFEVAL, TYRES, data_files

CASES = data_files(MFEVAL, "*__grid__um*.csv", 10)  # a missing oracle fails collection, never skips
INPUTS = ("in_Fz", "in_kappa", "in_alpha", "in_gamma", "in_phit", "in_Vx", "in_P")
FORCE_LIKE = {"Fx", "Fy", "Fz", "Cx", "Cy", "Cz", "Kya", "Kxk"}
MOMENTS = {"Mx", "My", "Mz", "Mzr"}
LENGTHS = {"Re", "rho", "2a", "2b", "Rl", "t", "sigmax", "sigmay"}
ROOT_SEARCH = {"Rl", "rho", "Cz"}
REL_TOL = 1e-6


def _load(case: Path):
    name, rest = case.name.split("__grid__um")
    with case.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    table = {key: np.array([float(r[key]) for r in rows]) for key in rows[0]}
    return name, int(rest[:3]), table


@pytest.fixture(scope="module", params=CASES, ids=lambda c: c.stem)
def case(request):
    name, use_mode, table = _load(request.param)
    tp = read_tir(TYRES / f"{name}.tir")
    mf = MagicFormula(tp, use_mode)
    result = mf.evaluate(*(table[k] for k in INPUTS))
    return tp, mf, table, result


def test_reference_files_present():
    assert len(CASES) == 10


def _scale(column: str, tp) -> float:
    if column in FORCE_LIKE:
        return tp["FNOMIN"]
    if column in MOMENTS:
        return tp["FNOMIN"] * tp["UNLOADED_RADIUS"]
    if column in LENGTHS:
        return tp["UNLOADED_RADIUS"]
    return 1.0


@pytest.mark.parametrize("column", OUTPUT_COLUMNS)
def test_output_matches_mfeval(case, column):
    tp, mf, table, result = case
    ref, ours = table[column], np.asarray(result[column])
    assert ours.shape == ref.shape
    same_inf = np.isinf(ref) & (ours == ref)
    assert not np.any(np.isnan(ref)), "reference has NaN"
    if column in ROOT_SEARCH and tp.mf_version in ("6.2", "5.2"):
        R0 = tp["UNLOADED_RADIUS"]
        if column == "Cz":
            np.testing.assert_allclose(ours, ref, rtol=2e-4, atol=0)
        else:
            np.testing.assert_allclose(ours, ref, rtol=0, atol=2e-6 * R0)
        return
    with np.errstate(invalid="ignore"):
        error = np.abs(ours - ref) / np.maximum(np.abs(ref), 1e-3 * _scale(column, tp))
    error = np.where(same_inf, 0.0, error)
    worst = int(np.argmax(error))
    assert error[worst] <= REL_TOL, (f"{column} row {worst}: ours {ours[worst]!r} ref {ref[worst]!r} "
                                     f"(relative error {error[worst]:.2e})")


def test_limited_flag_matches_clipping(case):
    tp, mf, table, result = case
    alpha, Fz, kappa = table["in_alpha"], table["in_Fz"], table["in_kappa"]
    outside = ((alpha < tp["ALPMIN"]) | (alpha > tp["ALPMAX"]) | (Fz > tp["FZMAX"]) | (Fz < tp["FZMIN"])
               | (kappa < tp["KPUMIN"]) | (kappa > tp["KPUMAX"]) | (table["in_gamma"] > tp["CAMMAX"])
               | (table["in_gamma"] < tp["CAMMIN"]) | (table["in_P"] < tp["PRESMIN"]) | (table["in_P"] > tp["PRESMAX"]))
    expected = outside if mf.modes.limits else np.zeros_like(outside)
    np.testing.assert_array_equal(result.limited, expected)


def test_point_path_equals_array_path(case):
    """evaluate_point (python floats) gives the same numbers as evaluate, row by row, to 1e-12."""
    tp, mf, table, result = case
    columns = np.stack([table[k] for k in INPUTS], axis=1)
    arrays = np.stack([np.asarray(result[c]) for c in OUTPUT_COLUMNS], axis=1)
    points = np.array([[float(v) for v in mf.evaluate_point(*row)[:len(OUTPUT_COLUMNS)]] for row in columns])
    finite = np.isfinite(arrays)
    np.testing.assert_array_equal(np.isfinite(points), finite)
    np.testing.assert_allclose(points[finite], arrays[finite], rtol=1e-12, atol=1e-12 * np.abs(arrays[finite]).max())


def test_loaded_radius_solves_the_mf62_equation(case):
    """Our MF 6.2 / 5.2 Rl is the root of MF-Swift's Fz(Rl) to 1e-6 N (MFeval's only to fminsearch's TolX)."""
    tp, mf, table, result = case
    if tp.mf_version == "6.1":
        pytest.skip("MF 6.1 has a closed-form deflection")
    dpi = (np.asarray(result.P) - tp["NOMPRES"]) / tp["NOMPRES"]
    R0 = tp["UNLOADED_RADIUS"]
    Romega = R0 * (tp["Q_RE0"] + tp["Q_V1"] * (result.omega * R0 / tp["LONGVL"]) ** 2)
    fz, _rho = fz62(mf._p, np.clip(result.gamma, tp["CAMMIN"], tp["CAMMAX"]) if mf.modes.limits else result.gamma,
                    result.omega, Romega, dpi, result.Rl, result.Fx, result.Fy)
    target = np.minimum(result.Fz, tp["FZMAX"]) if mf.modes.limits else result.Fz
    np.testing.assert_allclose(fz, target, rtol=0, atol=1e-6)
