"""Magic Formula properties beyond the MFeval grid: closed forms, symmetries, limit checks, low speed,
turn slip, road friction, broadcasting, and the float fast path == the array path (hypothesis)."""
from __future__ import annotations

import math
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tyre_node.physics.mf import OUTPUT_COLUMNS, MagicFormula, MFResult
from tyre_node.physics.tir import read_tir

from _paths import data_files

TYRES = Path(__file__).resolve().parents[1] / "config" / "tyres"
FILES = data_files(TYRES, "*.tir", 8)  # an empty set would fail collection, not skip
BOOK = read_tir(TYRES / "PacejkaBook_Defaults.tir")  # symmetric: no shifts, E = 0
MF61 = read_tir(TYRES / "MagicFormula61_Paramerters.tir")
MODES = (111, 211, 121, 112, 212)
_MODELS = {(f.name, m): MagicFormula(read_tir(f), m) for f in FILES for m in MODES}


def _close(a, b, rtol=1e-12, scale=1.0):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    both_nan = np.isnan(a) & np.isnan(b)
    same = (a == b) | both_nan
    with np.errstate(invalid="ignore"):
        return bool(np.all(same | (np.abs(a - b) <= rtol * np.maximum(np.abs(b), scale))))


@st.composite
def operating_points(draw):
    name, mode = draw(st.sampled_from(sorted(_MODELS)))
    mf = _MODELS[(name, mode)]
    tp = mf.tp
    wide = 1.3  # also beyond the ranges, where the limit checks act
    Fz = draw(st.floats(0.0, wide * tp["FZMAX"]))
    kappa = draw(st.floats(wide * tp["KPUMIN"], wide * tp["KPUMAX"]))
    alpha = draw(st.floats(wide * tp["ALPMIN"], wide * tp["ALPMAX"]))
    gamma = draw(st.floats(wide * tp["CAMMIN"], wide * tp["CAMMAX"]))
    phit = draw(st.floats(-0.5, 0.5)) if mf.modes.turn_slip else 0.0
    Vx = draw(st.one_of(st.floats(-2.0 * tp["LONGVL"], 2.0 * tp["LONGVL"]),
                        st.floats(-2.0 * tp["VXLOW"], 2.0 * tp["VXLOW"]), st.just(0.0)))
    P = draw(st.floats(0.5 * tp["NOMPRES"], 1.5 * tp["NOMPRES"]))
    omega = draw(st.one_of(st.none(), st.floats(-200.0, 200.0)))
    road = draw(st.floats(0.2, 1.5))
    return mf, (Fz, kappa, alpha, gamma, phit, Vx, P, omega, road)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(operating_points())
def test_point_path_equals_array_path_everywhere(case):
    mf, args = case
    point = mf.evaluate_point(*args)
    array = mf.evaluate(*args)
    assert isinstance(point, MFResult) and isinstance(point.Fx, float)
    for name, p_value, a_value in zip(OUTPUT_COLUMNS, point, array, strict=False):  # `limited`: below
        assert _close(p_value, a_value, scale=1e-300), (name, p_value, float(a_value))
    assert bool(point.limited) == bool(array.limited)


@settings(max_examples=150, deadline=None)
@given(operating_points())
def test_outputs_finite_at_moderate_speed(case):
    """No NaN/inf in the forces and moments for any input with |Vx| >= VXLOW (limit checks on)."""
    mf, (Fz, kappa, alpha, gamma, phit, Vx, P, omega, road) = case
    if not mf.modes.limits or abs(Vx) < mf.tp["VXLOW"]:
        return
    r = mf.evaluate_point(Fz, kappa, alpha, gamma, phit, Vx, P, None, road)
    for value in (r.Fx, r.Fy, r.Mx, r.My, r.Mz, r.Re, r.t, r.mux, r.muy):
        assert math.isfinite(value)


def _book_pure(Fz, kappa=0.0, alpha=0.0):
    """Pacejka (2012) 4.E9-4.E26 written out for the book tyre (all shifts, E and pressure terms 0)."""
    Fz0 = BOOK["FNOMIN"]
    dfz = (Fz - Fz0) / Fz0
    mux, muy = 1.0 - 0.1 * dfz, 1.0 - 0.05 * dfz  # PDX1 + PDX2 dfz, PDY1 + PDY2 dfz
    Cx, Cy = 1.6, 1.3
    Kxk = Fz * 16.0  # PKX1
    Kya = -15.0 * Fz0 * math.sin(2.0 * math.atan(Fz / (2.0 * Fz0)))  # PKY1, PKY4, PKY2
    Dx, Dy = mux * Fz, muy * Fz
    Bx = Kxk / (Cx * Dx + 1e-6)
    By = Kya / (Cy * Dy + 1e-6)
    return Dx * math.sin(Cx * math.atan(Bx * kappa)), Dy * math.sin(Cy * math.atan(By * alpha)), Kxk, Kya


@pytest.mark.parametrize("Fz", [1000.0, 4000.0, 7000.0])
@pytest.mark.parametrize("slip", [-0.4, -0.05, 0.0, 0.01, 0.2, 0.9])
def test_book_tyre_closed_form_pure_slip(Fz, slip):
    mf = MagicFormula(BOOK, 211)
    Fx, _, Kxk, _ = _book_pure(Fz, kappa=slip)
    _, Fy, _, Kya = _book_pure(Fz, alpha=slip)
    rx = mf.evaluate_point(Fz, slip, 0.0, 0.0, 0.0, 16.7, 220000.0)
    ry = mf.evaluate_point(Fz, 0.0, slip, 0.0, 0.0, 16.7, 220000.0)
    assert rx.Fx == pytest.approx(Fx, rel=1e-12, abs=1e-9)
    assert ry.Fy == pytest.approx(Fy, rel=1e-12, abs=1e-9)
    assert rx.Kxk == pytest.approx(Kxk, rel=1e-13) and ry.Kya == pytest.approx(Kya, rel=1e-13)


def test_slip_stiffness_is_the_slope_at_zero_and_peak_is_mu_fz():
    mf = MagicFormula(BOOK, 111)
    h = 1e-7
    r = mf.evaluate(4000.0, np.array([-h, h]), 0.0)
    assert (r.Fx[1] - r.Fx[0]) / (2 * h) == pytest.approx(float(r.Kxk[0]), rel=1e-6)
    r = mf.evaluate(4000.0, 0.0, np.array([-h, h]))
    assert (r.Fy[1] - r.Fy[0]) / (2 * h) == pytest.approx(float(r.Kya[0]), rel=1e-6)
    kappa = np.linspace(0.0, 1.0, 20001)
    r = mf.evaluate(4000.0, kappa, 0.0)
    assert r.Fx.max() == pytest.approx(4000.0 * float(r.mux[0]), rel=1e-7)


@given(st.floats(200.0, 9000.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
@settings(max_examples=100, deadline=None)
def test_book_tyre_is_odd_in_slip(Fz, kappa, alpha):
    mf = MagicFormula(BOOK, 111)
    a = mf.evaluate_point(Fz, kappa, alpha)
    b = mf.evaluate_point(Fz, -kappa, -alpha)
    scale = 1e-9 * Fz
    assert b.Fx == pytest.approx(-a.Fx, rel=1e-12, abs=scale)
    assert b.Fy == pytest.approx(-a.Fy, rel=1e-12, abs=scale)
    assert b.Mz == pytest.approx(-a.Mz, rel=1e-12, abs=scale * 0.3)


def test_combined_slip_reduces_forces():
    mf = MagicFormula(BOOK, 111)
    kappa = np.linspace(-0.5, 0.5, 41)
    pure = mf.evaluate(4000.0, kappa, 0.0)
    for alpha in (0.05, 0.1, 0.2):
        combined = mf.evaluate(4000.0, kappa, alpha)
        assert np.all(np.abs(combined.Fx) <= np.abs(pure.Fx) + 1e-9)
    alpha = np.linspace(-0.3, 0.3, 31)
    pure = mf.evaluate(4000.0, 0.0, alpha)
    combined = mf.evaluate(4000.0, 0.2, alpha)
    assert np.all(np.abs(combined.Fy) <= np.abs(pure.Fy) + 1e-9)


def test_limit_checks_clip_to_the_file_ranges():
    mf = MagicFormula(MF61, 111)
    tp = MF61
    at_max = mf.evaluate_point(tp["FZMAX"], tp["KPUMAX"], tp["ALPMAX"], tp["CAMMAX"], 0.0, 16.6, tp["PRESMAX"])
    beyond = mf.evaluate_point(1.5 * tp["FZMAX"], 2 * tp["KPUMAX"], 0.99 * math.pi / 2, 2 * tp["CAMMAX"], 0.0,
                               16.6, 2 * tp["PRESMAX"])
    assert beyond.limited and not at_max.limited
    for name in ("Fx", "Fy", "Mx", "Mz", "mux", "muy", "P", "Kya", "Kxk"):
        assert beyond[name] == pytest.approx(at_max[name], rel=1e-12), name
    assert beyond.Fz == 1.5 * tp["FZMAX"]  # the reported load is the input load, as MFeval
    off = MagicFormula(MF61, 211).evaluate_point(1.5 * tp["FZMAX"], 2 * tp["KPUMAX"], 1.5, 0.2, 0.0, 16.6)
    assert not off.limited and off.Fy != pytest.approx(beyond.Fy, rel=1e-3)


def test_curvature_factors_are_capped_only_with_limit_checks():
    strong = BOOK.with_overrides(PEX1=1.7, PEY1=1.4)
    capped = BOOK.with_overrides(PEX1=1.0, PEY1=1.0)
    for mode, equal in ((111, True), (211, False)):
        a = MagicFormula(strong, mode).evaluate(4000.0, np.linspace(-0.6, 0.6, 13), 0.1)
        b = MagicFormula(capped, mode).evaluate(4000.0, np.linspace(-0.6, 0.6, 13), 0.1)
        assert np.allclose(a.Fx, b.Fx, rtol=1e-13) is equal
        assert np.allclose(a.Fy, b.Fy, rtol=1e-13) is equal


def test_negative_muy_is_reported_positive_with_limit_checks():
    tp = BOOK.with_overrides(PDY1=-1.0)
    on = MagicFormula(tp, 111).evaluate_point(4000.0, 0.0, 0.1)
    off = MagicFormula(tp, 211).evaluate_point(4000.0, 0.0, 0.1)
    assert off.muy == pytest.approx(-1.0) and on.muy == pytest.approx(1.0)
    assert on.Fy == pytest.approx(off.Fy, rel=1e-14)


def test_low_speed_model():
    mf = MagicFormula(MF61, 111)
    still = mf.evaluate_point(5000.0, 0.1, 0.1, 0.02, 0.0, 0.0)
    for name in ("Fx", "Fy", "My", "Mz", "alpha", "kappa"):
        assert still[name] == 0.0, name
    assert all(math.isfinite(v) for v in still[:len(OUTPUT_COLUMNS)] if v is not None)
    # continuous through VXLOW, linear kappa reduction below it
    vxlow = MF61["VXLOW"]
    below = mf.evaluate_point(5000.0, 0.1, 0.1, 0.0, 0.0, vxlow * (1 - 1e-9))
    above = mf.evaluate_point(5000.0, 0.1, 0.1, 0.0, 0.0, vxlow * (1 + 1e-9))
    assert below.Fx == pytest.approx(above.Fx, rel=1e-6) and below.Fy == pytest.approx(above.Fy, rel=1e-6)
    half = mf.evaluate_point(5000.0, 0.1, 0.0, 0.0, 0.0, 0.5 * vxlow)
    assert half.kappa == pytest.approx(0.05, rel=1e-14)
    # no low-speed model without limit checks
    assert MagicFormula(MF61, 211).evaluate_point(5000.0, 0.1, 0.0, 0.0, 0.0, 0.5 * vxlow).kappa == 0.1


def test_reverse_running_flips_fx_and_my():
    mf = MagicFormula(MF61, 211)
    fwd = mf.evaluate_point(5000.0, 0.1, 0.0, 0.0, 0.0, 10.0)
    back = mf.evaluate_point(5000.0, 0.1, 0.0, 0.0, 0.0, -10.0)
    assert back.Fx == pytest.approx(-fwd.Fx, rel=1e-12) and back.My == pytest.approx(-fwd.My, rel=1e-12)


@pytest.mark.parametrize("name", ["PacejkaBook_Defaults.tir", "MagicFormula52_Paramerters.tir",
                                  "MagicFormula61_Paramerters.tir", "MagicFormula62_Paramerters.tir",
                                  "FSAE_Defaults.tir"])
def test_turn_slip_mode_without_spin_equals_plain_mode(name):
    tp = read_tir(TYRES / name)
    kappa, alpha = np.meshgrid(np.linspace(-0.3, 0.3, 7), np.linspace(-0.2, 0.2, 9))
    plain = MagicFormula(tp, 111).evaluate(tp["FNOMIN"], kappa, alpha)
    spin = MagicFormula(tp, 112).evaluate(tp["FNOMIN"], kappa, alpha)
    for column in OUTPUT_COLUMNS:
        assert _close(spin[column], plain[column], rtol=1e-10, scale=1e-6), column


def test_turn_slip_reduces_peak_side_force():
    mf = MagicFormula(MF61, 112)
    alpha = np.linspace(0.0, 0.3, 61)
    peaks = [np.abs(mf.evaluate(6000.0, 0.0, alpha, 0.0, phit).Fy).max() for phit in (0.0, 0.2, 0.5, 1.0)]
    assert all(b < a for a, b in pairwise(peaks))
    assert np.all(np.isfinite(mf.evaluate(6000.0, 0.05, alpha, 0.02, 0.3).Mz))


def test_road_friction_scales_lmux_and_lmuy():
    mf = MagicFormula(MF61, 111)
    dry = mf.evaluate_point(6000.0, 0.1, 0.05)
    assert mf.evaluate_point(6000.0, 0.1, 0.05, road_friction=1.0) == dry
    wet = mf.evaluate_point(6000.0, 0.1, 0.05, road_friction=0.6)
    assert wet.mux == pytest.approx(0.6 * dry.mux, rel=1e-14) and wet.muy == pytest.approx(0.6 * dry.muy, rel=1e-14)
    scaled = MagicFormula(MF61.with_overrides(LMUX=0.6 * MF61["LMUX"], LMUY=0.6 * MF61["LMUY"]), 111)
    same = scaled.evaluate_point(6000.0, 0.1, 0.05)
    for column in OUTPUT_COLUMNS:
        assert wet[column] == pytest.approx(same[column], rel=1e-13), column
    per_point = mf.evaluate(6000.0, 0.1, 0.05, road_friction=np.array([1.0, 0.6]))
    assert per_point.Fx[0] == pytest.approx(dry.Fx, rel=1e-12) and per_point.Fx[1] == pytest.approx(wet.Fx, rel=1e-12)


def test_given_omega_is_used():
    mf = MagicFormula(MF61, 111)
    free = mf.evaluate_point(6000.0, 0.0, 0.0)
    assert free.omega == pytest.approx(MF61["LONGVL"] / free.Re, rel=1e-9)
    spun = mf.evaluate_point(6000.0, 0.0, 0.0, omega=80.0)
    assert spun.omega == pytest.approx(80.0, rel=1e-15) and spun.Re != free.Re
    assert mf.evaluate_point(6000.0, 0.0, 0.0, omega=0.0).omega == free.omega  # 0 means "not given"
    mixed = mf.evaluate(6000.0, 0.0, 0.0, omega=np.array([0.0, 80.0]))
    assert mixed.omega[0] == free.omega and mixed.omega[1] == spun.omega
    assert mixed.Re[0] == pytest.approx(free.Re, rel=1e-14) and mixed.Re[1] == pytest.approx(spun.Re, rel=1e-14)


def test_broadcasting_and_chunking():
    mf = MagicFormula(MF61, 111)
    r = mf.evaluate(np.array([[3000.0], [6000.0], [9000.0]]), np.linspace(-0.2, 0.2, 4), 0.05)
    assert r.Fx.shape == (3, 4) and r.limited.shape == (3, 4) and r["2a"].shape == (3, 4)
    assert r.Fx[1, 2] == pytest.approx(mf.evaluate_point(6000.0, np.linspace(-0.2, 0.2, 4)[2], 0.05).Fx, rel=1e-12)
    rng = np.random.default_rng(1)
    kappa = rng.uniform(-0.3, 0.3, 20000)
    whole = mf.evaluate(5000.0, kappa, 0.05)
    parts = np.concatenate([mf.evaluate(5000.0, kappa[i:i + 3000], 0.05).Fy for i in range(0, 20000, 3000)])
    assert np.array_equal(whole.Fy, parts)
    scalar = mf.evaluate(5000.0, 0.1, 0.05)
    assert scalar.Fx.shape == () and r.as_dict().keys() == set(OUTPUT_COLUMNS)


@pytest.mark.parametrize("bad", [0, 11, 113, 311, 1111, 131, 2.5, "abc"])
def test_invalid_use_mode(bad):
    with pytest.raises(ValueError):
        MagicFormula(BOOK, bad)
