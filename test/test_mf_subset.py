"""Output subsets (``outputs=``, `point_kernel`) and the numba-compiled point path behind them.

The subset paths must give exactly what the full evaluation gives for the outputs they keep: bit
for bit on the array path (same numpy operations; a subset without radii skips them), and on the
compiled point path to 1e-12 relative (numba calls libm where numpy may use its own SIMD maths).
The compiled point path must equal the interpreted array `solver.solve` to that tolerance at random
operating points, NaN and inf included.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tyre_node.physics.mf import OUTPUT_COLUMNS, WHEEL_OUTPUTS, MagicFormula, result_type, solver
from tyre_node.physics.tir import read_tir

from _paths import MFEVAL, TYRES, data_files

FILES = data_files(TYRES, "*.tir", 8)
CASES = data_files(MFEVAL, "*__grid__um*.csv", 10)
INPUTS = ("in_Fz", "in_kappa", "in_alpha", "in_gamma", "in_phit", "in_Vx", "in_P")
_MODELS = {(f.name, m): MagicFormula(read_tir(f), m) for f in FILES for m in (111, 212)}
# a few fixed subsets: the wheel's (no radii), the loaded-radius root search alone, and the
# aligning moment with the rolling radius iteration
SUBSETS = (WHEEL_OUTPUTS, ("Rl", "rho", "Cz", "limited"), ("Mz", "t", "2a", "Mzr", "omega", "Re"),
           ("Fx",), ("Fx", "Fy"), ("Fy", "mux", "muy", "Kxk", "Kya", "omega", "Re", "alpha", "P"))  # forces only


def _identical(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


def _close(a: float, b: float, rtol: float = 1e-12) -> bool:
    if a == b or (np.isnan(a) and np.isnan(b)):
        return True
    return abs(a - b) <= rtol * max(abs(a), abs(b), 1e-300)


def _table(case: Path):
    name, rest = case.name.split("__grid__um")
    with case.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return name, int(rest[:3]), [np.array([float(r[k]) for r in rows]) for k in INPUTS]


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.stem)
def test_subset_equals_full_on_the_oracle_grid(case):
    name, use_mode, inputs = _table(case)
    mf = MagicFormula(read_tir(TYRES / f"{name}.tir"), use_mode)
    full = mf.evaluate(*inputs)
    subset = mf.evaluate(*inputs, outputs=WHEEL_OUTPUTS)
    assert type(subset) is result_type(WHEEL_OUTPUTS) and subset._fields == WHEEL_OUTPUTS
    for field in WHEEL_OUTPUTS:
        assert _identical(getattr(subset, field), getattr(full, field)), field
    point = mf.point_kernel(WHEEL_OUTPUTS)
    for row in range(0, len(inputs[0]), 3):
        args = [float(column[row]) for column in inputs]
        fast, slow = point(*args), mf.evaluate_point(*args)
        assert fast == mf.evaluate_point(*args, outputs=WHEEL_OUTPUTS)
        for field, value in zip(WHEEL_OUTPUTS, fast, strict=True):
            assert _close(value, getattr(slow, field)), (row, field, value, getattr(slow, field))


@st.composite
def operating_points(draw):
    key = draw(st.sampled_from(sorted(_MODELS)))
    mf = _MODELS[key]
    tp = mf.tp
    wide = 1.3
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
    outputs = draw(st.sampled_from(SUBSETS))
    return mf, (Fz, kappa, alpha, gamma, phit, Vx, P, omega, road), outputs


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(operating_points())
def test_any_subset_equals_full_everywhere(case):
    mf, args, outputs = case
    full_array, full_point = mf.evaluate(*args), mf.evaluate_point(*args)
    sub_array = mf.evaluate(*args, outputs=outputs)
    sub_point = mf.evaluate_point(*args, outputs=outputs)
    for name, a_value, p_value in zip(outputs, sub_array, sub_point, strict=True):
        assert _identical(a_value, full_array[name]), name
        assert _close(float(p_value), float(full_point[name])), (name, p_value, full_point[name])
    if "limited" in outputs:
        assert isinstance(sub_point.limited, bool)


@pytest.mark.parametrize("tyre", FILES, ids=lambda f: f.stem)
def test_compiled_point_equals_array_solve(tyre):
    """numba's compilation of the equations gives the array path's numbers (1e-12), NaN/inf included."""
    rng = np.random.default_rng(7)
    for use_mode in (111, 212):
        mf = MagicFormula(read_tir(tyre), use_mode)
        tp, p, m = mf.tp, mf._p, mf.modes
        n = 300
        args = [rng.uniform(0.0, 1.3 * tp["FZMAX"], n), rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n),
                rng.uniform(-0.1, 0.1, n), rng.uniform(-0.3, 0.3, n) if m.turn_slip else np.zeros(n),
                np.concatenate([rng.uniform(-1.5, 1.5, 30), [0.0], rng.uniform(-40.0, 40.0, n - 31)]),
                rng.uniform(0.7, 1.3, n) * tp["NOMPRES"]]
        omega = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(-100.0, 100.0, n))
        road = rng.uniform(0.3, 1.2, n)
        with np.errstate(all="ignore"):
            expected = solver.solve(p, m, *args, omega, road)
        for i in range(n):
            point = mf.evaluate_point(*(float(a[i]) for a in args), float(omega[i]), float(road[i]))
            for name, a, b in zip(OUTPUT_COLUMNS + ["limited"], point, expected, strict=True):
                assert _close(float(a), float(np.broadcast_to(b, (n,))[i])), (use_mode, i, name, a)


def test_radii_are_skipped_only_when_not_asked_for():
    mf = MagicFormula(read_tir(TYRES / "MagicFormula62_Paramerters.tir"), 111)
    args = (np.linspace(1000.0, 8000.0, 50), 0.05, 0.03, 0.02)
    full = mf.evaluate(*args)
    wheel = mf.evaluate(*args, outputs=WHEEL_OUTPUTS + ("t",))
    for field in wheel._fields:
        assert _identical(getattr(wheel, field), getattr(full, field)), field
    with np.errstate(all="ignore"):
        skipped = solver.solve(mf._p, mf.modes, *(np.broadcast_to(a, (50,)) for a in args), 0.0, 16.7,
                               2.2e5, None, 1.0, radii=False)
    radius_columns = [OUTPUT_COLUMNS.index(c) for c in ("Re", "omega", "rho", "Rl", "Cz")]
    assert all(np.isnan(skipped[i]).all() for i in radius_columns)
    assert not any(np.isnan(full[i]).any() for i in radius_columns)


def test_moments_are_skipped_only_when_not_asked_for():
    """Forces-only subsets (a fitter's Fx and Fy stages) stop before the moments: the same forces
    bit for bit, the moment columns NaN."""
    for use_mode in (111, 212):
        mf = MagicFormula(read_tir(TYRES / "MagicFormula62_Paramerters.tir"), use_mode)
        args = (np.linspace(1000.0, 8000.0, 50), 0.05, 0.03, 0.02, 0.1 if mf.modes.turn_slip else 0.0)
        full = mf.evaluate(*args)
        forces = mf.evaluate(*args, outputs=("Fx", "Fy", "muy", "Kya"))
        for field in forces._fields:
            assert _identical(getattr(forces, field), getattr(full, field)), field
        with np.errstate(all="ignore"):
            skipped = solver.solve(mf._p, mf.modes, *(np.broadcast_to(a, (50,)) for a in args), 16.7,
                                   2.2e5, None, 1.0, moments=False)
        for name in ("Mx", "My", "Mz", "t", "Mzr", "2a", "Rl", "sigmax"):
            assert np.isnan(skipped[OUTPUT_COLUMNS.index(name)]).all() and not np.isnan(full[name]).any(), name


def test_outputs_validation_and_names():
    mf = _MODELS[("PacejkaBook_Defaults.tir", 111)]
    r = mf.evaluate(4000.0, 0.05, 0.02, outputs=("2a", "Fy", "limited"))
    assert r._fields == ("a2", "Fy", "limited") and r["2a"] == r.a2 == r[0]
    assert r.a2 == mf.evaluate(4000.0, 0.05, 0.02)["2a"]
    with pytest.raises(ValueError, match="unknown"):
        mf.evaluate(4000.0, 0.05, 0.02, outputs=("Fx", "instKya"))
    with pytest.raises(ValueError, match="twice"):
        mf.evaluate_point(4000.0, 0.05, 0.02, outputs=("a2", "2a"))
    assert mf.point_kernel(("Fx",)) is mf.point_kernel(["Fx"])


def test_negative_pressure_gives_numpy_values_on_the_point_path():
    """A negative pressure makes a NaN power; the compiled point path gives the array path's values."""
    mf = _MODELS[("MagicFormula61_Paramerters.tir", 212)]
    point = mf.point_kernel(WHEEL_OUTPUTS)(4000.0, 0.05, 0.02, 0.0, 0.0, 20.0, -1.0)
    with np.errstate(all="ignore"):
        array = mf.evaluate(4000.0, 0.05, 0.02, 0.0, 0.0, 20.0, -1.0, outputs=WHEEL_OUTPUTS)
    assert all(_close(float(a), b) for a, b in zip(array[:-1], point[:-1], strict=True))
    assert isinstance(point.limited, bool) and point.limited == bool(array.limited)


def test_every_tyre_file_gives_the_same_compiled_record_type():
    """One compile of kernel.point serves every file: the record's fields do not depend on the file."""
    from tyre_node.physics.mf import _Params
    from tyre_node.physics.tir import MFEVAL_DEFAULTS
    dtypes = set()
    for tyre in FILES:
        mf = _MODELS[(tyre.name, 111)]
        computed = set(vars(mf._p)) - set(mf.tp.params)
        assert computed <= set(_Params.DERIVED), computed - set(_Params.DERIVED)
        dtypes.add(mf._record.dtype)
    assert len(dtypes) == 1
    assert set(MFEVAL_DEFAULTS) <= set(next(iter(dtypes)).names)


def test_every_equation_module_is_compiled_and_in_the_cache_digest():
    """kernel.EQUATION_MODULES registers the functions with numba and digests their source for the
    cache key: a new equation module left out of it would neither compile nor invalidate the cache."""
    from pathlib import Path

    from tyre_node.physics.mf import kernel
    folder = Path(kernel.__file__).parent
    equations = {f.stem for f in folder.glob("*.py")} - {"__init__", "kernel", "modes"}
    assert {m.__name__.rsplit(".", 1)[1] for m in kernel.EQUATION_MODULES} == equations
    record = _MODELS[("PacejkaBook_Defaults.tir", 111)]._record
    assert f"equations_{kernel.equations_digest()}" in record.dtype.names
