"""Turn slip (useMode 112/212) on the MF 5.2 example file against MFeval 4.0 (issue 13 item 5).

MFeval's zeta7 = (2/pi)*acos(Mzp90/|Drp|) goes complex when the argument leaves [-1, 1] (MATLAB's acos
of a real > 1), the complex Cr flows into Mzr = Dr*cos(Cr*atan(Br*alpha_r_eq)) and MFeval reports the
real parts. The model does the same in real arithmetic (turnslip.py, moments.mz). The references:

- the MFeval 4.0 point quoted in the issue (5 significant digits, so checked to half a unit of the
  last digit: 5e-5 N m, about 7e-6 relative);
- MFeval's complex arithmetic itself: the same numpy equations with `mz_zetas` replaced by MFeval's
  formulas verbatim (no clamping, complex acos), real part taken, at 4000 random operating points
  across the file's ranges, in both modes (1e-12 relative);
- the closed-form limits: at phit = gamma = 0 turn-slip mode equals the plain mode
  (test_mf_properties.py), and Mzr is continuous where |Mzp90/Drp| crosses 1.
No MATLAB/Octave run of MFeval is possible here (no MFeval source in the repository), so no further
MFeval points exist.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tyre_node.physics.mf import MagicFormula, solver
from tyre_node.physics.mf.turnslip import MzZetas
from tyre_node.physics.tir import read_tir

TYRES = Path(__file__).resolve().parents[1] / "config" / "tyres"
MF52 = read_tir(TYRES / "MagicFormula52_Paramerters.tir")

# issue 13: MFeval 4.0, use mode 112 (the model gave +27.137 N m before the complex zeta7)
ISSUE_POINT = dict(Fz=9219.6497, kappa=-0.587797, alpha=0.227037, gamma=-0.0421728, phit=0.330884,
                   Vx=15.99964, P=193042.2)
ISSUE_MZ = -7.0466


def test_issue_point_matches_mfeval():
    mf = MagicFormula(MF52, 112)
    array = mf.evaluate(**ISSUE_POINT)
    point = mf.evaluate_point(**ISSUE_POINT)
    assert abs(float(array.Mz) - ISSUE_MZ) <= 5e-5
    assert point.Mz == pytest.approx(float(array.Mz), rel=1e-12)
    assert point.Mzr == pytest.approx(float(array.Mzr), rel=1e-12)


def _mfeval_mz_zetas(p, Fz, dfz, gamma, phit, phi, muy, Gyk, epsilon_gamma, zeta2):
    """MFeval 4.0 calculateMz0's zeta5..zeta8, written out with complex acos (MATLAB semantics)."""
    R0 = p.UNLOADED_RADIUS
    zeta5 = np.cos(np.arctan(p.QDTP1 * R0 * phi))
    zeta6 = np.cos(np.arctan(p.QBRP1 * R0 * phi))
    Mzp_inf = p.QCRP1 * np.abs(muy) * R0 * Fz * np.sqrt(Fz / p.Fz0_prime) * p.LMP
    Mzp_inf = np.where(Mzp_inf < 0.0, 1e-6, Mzp_inf)
    CDrp = p.QDRP1
    DDrp = Mzp_inf / np.sin(0.5 * np.pi * CDrp)
    Kzgr0 = Fz * R0 * (p.QDZ8 * p.QDZ9 * dfz + (p.QDZ10 + p.QDZ11 * dfz * np.abs(gamma))) * p.LKZC
    BDrp = Kzgr0 / (CDrp * DDrp * (1.0 - epsilon_gamma))
    Drp = DDrp * np.sin(CDrp * np.arctan(BDrp * R0 * phit))
    Mzp90 = Mzp_inf * (2.0 / np.pi) * np.arctan(p.QCRP2 * R0 * np.abs(phit)) * Gyk
    zeta7 = (2.0 / np.pi) * np.arccos((Mzp90 / np.abs(Drp)).astype(complex))
    _COMPLEX_ZETA7.append(np.imag(zeta7) != 0.0)
    return MzZetas(0.0, zeta2, zeta5, zeta6, zeta7, 0.0, 1.0 + Drp)


_COMPLEX_ZETA7: list[np.ndarray] = []


def _random_points(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    tp = MF52
    return dict(Fz=rng.uniform(tp["FZMIN"], tp["FZMAX"], n), kappa=rng.uniform(tp["KPUMIN"], tp["KPUMAX"], n),
                alpha=rng.uniform(tp["ALPMIN"], tp["ALPMAX"], n), gamma=rng.uniform(tp["CAMMIN"], tp["CAMMAX"], n),
                phit=rng.uniform(-1.0, 1.0, n), Vx=rng.uniform(2.0, 40.0, n),
                P=rng.uniform(0.8, 1.2, n) * tp["NOMPRES"])


@pytest.mark.parametrize("use_mode", [112, 212])
def test_mz_follows_mfeval_complex_zeta7(monkeypatch, use_mode):
    mf = MagicFormula(MF52, use_mode)
    x = _random_points(2000, seed=use_mode)
    ours = mf.evaluate(**x)
    args = [x[k] for k in ("Fz", "kappa", "alpha", "gamma", "phit", "Vx", "P")]
    monkeypatch.setattr(solver, "mz_zetas", _mfeval_mz_zetas)
    with np.errstate(all="ignore"):
        ref = solver.solve(mf._p, mf.modes, *args, None, 1.0)
    Mz_ref, Mzr_ref = np.real(ref[5]), np.real(ref[21])
    assert _COMPLEX_ZETA7.pop().mean() > 0.3, "the random points must exercise the complex zeta7"
    np.testing.assert_allclose(ours.Mzr, Mzr_ref, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ours.Mz, Mz_ref, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ours.Fy, np.real(ref[1]), rtol=1e-13, atol=1e-9)  # untouched


def test_mzr_is_continuous_where_zeta7_turns_complex():
    # with this file |Mzp90/Drp| grows through 1 near Fz = 2.7 kN (and is infinite at Fz = FNOMIN,
    # where MFeval's Kzgr0 = Fz*R0*QDZ8*QDZ9*dfz vanishes): Mzr must pass the boundary without a step
    mf = MagicFormula(MF52, 212)
    Fz = np.linspace(2000.0, 4000.0, 4001)
    r = mf.evaluate(Fz, 0.05, 0.1, 0.02, 0.2)
    steps = np.abs(np.diff(r.Mzr))
    assert np.all(np.isfinite(r.Mzr))
    assert steps.max() < 3.0 * np.median(steps)


@pytest.mark.parametrize("use_mode", [112, 212])
def test_mfevals_kzgr0_singularity_at_fnomin_is_flagged(use_mode):
    """MFeval's Kzgr0 = Fz*R0*(QDZ8*QDZ9*dfz + QDZ10 + ...) vanishes at dfz = 0 on this file (no QDZ10):
    |Mzp90/Drp| grows without bound towards that load (turnslip.py docstring). Every point of MFeval's
    complex zeta7, the singularity's neighbourhood included, is flagged `limited`; at phit = 0 nothing is."""
    mf = MagicFormula(MF52, use_mode)
    Fz0 = MF52["FNOMIN"] * MF52.get("LFZO", 1.0)
    near = mf.evaluate(Fz0 + np.array([0.0, 1.0, 10.0, 100.0]), 0.05, 0.1, 0.02, 0.2)
    assert abs(near.Mzr[0]) > 1e100 and abs(near.Mzr[1]) > abs(near.Mzr[2]) > abs(near.Mzr[3])
    assert np.all(near.limited) and mf.evaluate_point(Fz0, 0.05, 0.1, 0.02, 0.2).limited
    still = mf.evaluate(Fz0, 0.05, 0.1, 0.02, 0.0)
    assert np.isfinite(still.Mz) and not still.limited
    x = _random_points(2000, seed=7)
    complex_zeta7 = mf.evaluate(**x).limited & ~MagicFormula(MF52, use_mode - 1).evaluate(**x).limited
    assert complex_zeta7.mean() > 0.3  # the share of complex zeta7 (test_mz_follows_mfeval_complex_zeta7)
