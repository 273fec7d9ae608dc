"""The shared wheel evaluator: step (node) == replay (trainer), transient brush -> steady brush,
stamp restarts, and the pacejka output is the Magic Formula itself."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tyre_node.physics.brush import BrushParams, brush_forces, brush_params_from_mf
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.physics.wheel import WheelInput, WheelModel, WheelState, replay, step
from tyre_node.resources import default_tir_path, package_share

MS = 1_000_000


@pytest.fixture(scope="module")
def mf() -> MagicFormula:
    return MagicFormula(read_tir(default_tir_path()), use_mode=111)


def inputs_as_arrays(samples: list[WheelInput], model: WheelModel) -> dict[str, np.ndarray]:
    """Stack WheelInput samples into replay()'s inputs (None Vx / P resolved to the model defaults)."""
    out: dict[str, np.ndarray] = {}
    for name in ("Fz", "kappa", "alpha", "gamma", "phit", "road_friction"):
        out[name] = np.array([getattr(s, name) for s in samples], dtype=float)
    out["Vx"] = np.array([model.default_vx if s.Vx is None else s.Vx for s in samples], dtype=float)
    out["P"] = np.array([model.default_pressure if s.P is None else s.P for s in samples], dtype=float)
    omegas = [s.omega for s in samples]
    if any(o is not None for o in omegas):
        # the MF treats omega None and 0 alike (solved from kappa), so a missing one becomes 0
        out["omega"] = np.array([0.0 if o is None else o for o in omegas], dtype=float)
    return out


def random_samples(rng: np.random.Generator, n: int) -> list[WheelInput]:
    fz = np.clip(4000 + 1500 * rng.standard_normal(n), -50, 9000)
    kappa = np.clip(np.cumsum(0.01 * rng.standard_normal(n)), -0.9, 0.9)
    alpha = np.clip(np.cumsum(0.01 * rng.standard_normal(n)), -0.4, 0.4)
    vx = np.abs(15 + 10 * rng.standard_normal(n))
    return [WheelInput(Fz=float(f), kappa=float(k), alpha=float(a), gamma=float(g), Vx=float(v),
                       P=float(p), road_friction=float(mu))
            for f, k, a, g, v, p, mu in zip(fz, kappa, alpha, rng.uniform(-0.05, 0.05, n), vx,
                                            rng.uniform(1.8e5, 2.6e5, n), rng.uniform(0.5, 1.1, n), strict=True)]


def random_stamps(rng: np.random.Generator, n: int) -> np.ndarray:
    steps = rng.integers(1, 5 * MS, n)
    steps[rng.random(n) < 0.02] = -30 * MS           # stamp jumps backwards
    steps[rng.random(n) < 0.02] = 900 * MS           # gaps beyond max_gap
    steps[rng.random(n) < 0.02] = 0                  # duplicated stamps
    return 10**12 + np.cumsum(steps)


def run_steps(model: WheelModel, samples: list[WheelInput], stamps: np.ndarray) -> dict[str, np.ndarray]:
    state = WheelState()
    outs = [step(model, state, s, int(t)) for s, t in zip(samples, stamps, strict=True)]
    return {"pacejka": np.array([o.pacejka for o in outs]), "brush": np.array([o.brush for o in outs]),
            "limited": np.array([o.limited for o in outs]), "restarted": np.array([o.restarted for o in outs]),
            "kappa": np.array([o.kappa_relaxed for o in outs]), "alpha": np.array([o.alpha_relaxed for o in outs])}


MODELS = {
    "derived": {},
    "pacejka_transient": {"pacejka_transient": True},
    "explicit_brush_and_lengths": {"brush": BrushParams(cpx=9e6, cpy=-8e6, a=0.06, mu_x=1.1, mu_y=1.0,
                                                        static_ratio=1.2),
                                   "relaxation_lengths": (0.2, 0.45)},
    "static_ratio": {"static_ratio": 1.3, "max_gap_s": 0.05},
    "nonlinear_relaxation": {"relaxation": "nonlinear"},
    "nonlinear_with_lengths_and_transient_mf": {"relaxation": "nonlinear", "relaxation_lengths": (0.2, 0.45),
                                                "pacejka_transient": True, "relaxation_fade_speed": 12.0},
}


@pytest.mark.parametrize("options", MODELS.values(), ids=MODELS.keys())
def test_step_equals_replay(mf: MagicFormula, options: dict) -> None:
    rng = np.random.default_rng(42)
    n = 1500
    samples = random_samples(rng, n)
    stamps = random_stamps(rng, n)
    model = WheelModel(mf, **options)
    stepped = run_steps(model, samples, stamps)
    replayed = replay(model, inputs_as_arrays(samples, model), stamps)
    fnomin = mf.tp["FNOMIN"]
    scale = np.array([fnomin, fnomin, fnomin, fnomin * 0.3, fnomin * 0.3, fnomin * 0.3])
    # same equations on both paths; only rounding differs (numpy vs math, scan order)
    np.testing.assert_array_less(np.abs(replayed.pacejka - stepped["pacejka"]) / scale, 1e-11)
    np.testing.assert_array_less(np.abs(replayed.brush - stepped["brush"]) / scale, 1e-11)
    np.testing.assert_array_equal(replayed.limited, stepped["limited"])
    np.testing.assert_array_equal(replayed.restarted, stepped["restarted"])
    np.testing.assert_allclose(replayed.kappa_relaxed, stepped["kappa"], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(replayed.alpha_relaxed, stepped["alpha"], rtol=1e-12, atol=1e-15)
    assert stepped["restarted"].sum() > 20       # the series really exercised the restarts
    assert np.all(np.isfinite(replayed.pacejka)) and np.all(np.isfinite(replayed.brush))


def _relaxed_series(model: WheelModel, kappa: np.ndarray, alpha: np.ndarray, vx: float, dt_ms: int = 10,
                    fz: float = 4000.0) -> tuple[np.ndarray, np.ndarray]:
    samples = [WheelInput(Fz=fz, kappa=float(k), alpha=float(a), Vx=vx) for k, a in zip(kappa, alpha, strict=True)]
    run = run_steps(model, samples, 10**9 + dt_ms * MS * np.arange(len(samples)))
    return run["kappa"], run["alpha"]


def _ramp_then_hold(u: float, h: float, n: int) -> np.ndarray:
    """Closed form of sigma x' = |Vx| (u(t) - x) at t = k dt, x(0) = 0, for an input rising linearly from 0
    to u over the first step and held after (h = |Vx| dt / sigma): x(dt) = u (1 - (1 - e^-h) / h)."""
    first = u * (1.0 - -math.expm1(-h) / h)
    k = np.arange(n)
    return np.where(k == 0, 0.0, u + (first - u) * np.exp(-h * (k - 1)))


def test_nonlinear_relaxation_is_the_linear_one_in_the_linear_range(mf: MagicFormula) -> None:
    """Chord share 1 (|F| = |K slip| to O(slip^2)): a 1e-4 slip step above the fade speed relaxes with
    sigma0, the linear model's length: the linear model as the closed form x_n = u (1 - exp(-Vx t_n / sigma0))
    of a held step, the non-linear one (first-order hold: the input ramps over the first step) as the
    closed form of a ramp, then a hold."""
    n, vx = 60, 20.0
    kappa = np.r_[0.0, np.full(n - 1, 1e-4)]
    alpha = np.r_[0.0, np.full(n - 1, -1e-4)]
    lin = _relaxed_series(WheelModel(mf), kappa, alpha, vx)
    nonlin = _relaxed_series(WheelModel(mf, relaxation="nonlinear"), kappa, alpha, vx)
    r = mf.evaluate_point(4000.0, 1e-4, -1e-4, 0.0, 0.0, vx, mf.tp["INFLPRES"])
    t = 0.01 * np.arange(n)
    closed_kappa = 1e-4 * -np.expm1(-vx * t / abs(r.sigmax))
    np.testing.assert_allclose(lin[0][1:], closed_kappa[1:], rtol=1e-9)
    ramp_kappa = _ramp_then_hold(1e-4, vx * 0.01 / abs(r.sigmax), n)
    np.testing.assert_allclose(nonlin[0][1:], ramp_kappa[1:], rtol=1e-5)        # share 1 - O(1e-6)
    ramp_tan = _ramp_then_hold(math.tan(-1e-4), vx * 0.01 / abs(r.sigmay), n)
    np.testing.assert_allclose(np.tan(nonlin[1][1:]), ramp_tan[1:], rtol=1e-5)


def test_nonlinear_relaxation_is_faster_in_sliding_and_has_no_lag_at_low_speed(mf: MagicFormula) -> None:
    """Full sliding: the chord share |F| / |K kappa| is far below 1 (towards the floor), so a lock relaxes
    faster than the linear model; below half the fade speed sigma_kappa is 0: no lag at all (kappa' =
    kappa exactly), while the slip angle still lags (the fade is longitudinal only)."""
    n = 40
    lock = np.r_[0.0, np.full(n - 1, -1.0)]
    zero = np.zeros(n)
    lin, _ = _relaxed_series(WheelModel(mf), lock, zero, 15.0)
    nonlin, _ = _relaxed_series(WheelModel(mf, relaxation="nonlinear"), lock, zero, 15.0)
    assert np.all(nonlin[1:4] < lin[1:4] - 1e-3)            # nearer the input -1 on the early samples
    # the first step: the linear pass's slip kappa_l, the share there from the MF, the exact exponential step
    r = mf.evaluate_point(4000.0, -1.0, 0.0, 0.0, 0.0, 15.0, mf.tp["INFLPRES"])
    sigma0 = abs(r.sigmax)
    kappa_l = _ramp_then_hold(-1.0, 15.0 * 0.01 / sigma0, 2)[1]          # the linear pass: a ramp to -1
    c = mf.evaluate_point(4000.0, kappa_l, 0.0, 0.0, 0.0, 15.0, mf.tp["INFLPRES"])
    share = abs(c.Fx) / abs(c.Kxk * kappa_l)
    assert 0.05 < share < 0.9
    assert nonlin[1] == pytest.approx(_ramp_then_hold(-1.0, 15.0 * 0.01 / (sigma0 * share), 2)[1], rel=1e-12)
    slow_kappa, slow_alpha = _relaxed_series(WheelModel(mf, relaxation="nonlinear"), lock,
                                             np.r_[0.0, np.full(n - 1, 0.05)], 2.4)
    np.testing.assert_array_equal(slow_kappa, lock)
    assert abs(slow_alpha[1]) < 0.05 * 0.5                     # alpha' still relaxes (sigma_alpha > 0)


def test_pacejka_output_is_the_magic_formula(mf: MagicFormula) -> None:
    model = WheelModel(mf)
    state = WheelState()
    inp = WheelInput(Fz=4500.0, kappa=0.04, alpha=-0.06, gamma=0.02, Vx=20.0, P=2.3e5, road_friction=0.8)
    out = step(model, state, inp, 0)
    r = mf.evaluate_point(4500.0, 0.04, -0.06, 0.02, 0.0, 20.0, 2.3e5, None, 0.8)
    assert out.pacejka == (r.Fx, r.Fy, r.Fz, r.Mx, r.My, r.Mz)
    assert out.brush[2:5] == (4500.0, 0.0, 0.0)
    # defaults: Vx and P from the .tir
    default = step(model, WheelState(), WheelInput(Fz=4000.0, kappa=0.01, alpha=0.01), 0)
    r = mf.evaluate_point(4000.0, 0.01, 0.01, 0.0, 0.0, mf.tp["LONGVL"], mf.tp["INFLPRES"])
    assert default.pacejka[1] == r.Fy


def test_transient_brush_converges_to_steady_brush(mf: MagicFormula) -> None:
    model = WheelModel(mf)
    state = WheelState()
    step(model, state, WheelInput(Fz=4000.0, kappa=0.0, alpha=0.0, Vx=16.7), 0)
    target = WheelInput(Fz=4000.0, kappa=0.06, alpha=math.radians(5.0), Vx=16.7)
    outs = [step(model, state, target, i * MS) for i in range(1, 2000)]   # > 60 time constants
    r = mf.evaluate(np.array([4000.0]), np.array([0.06]), np.array([math.radians(5.0)]), 0.0, 0.0, 16.7,
                    mf.tp["INFLPRES"])
    steady = brush_forces(brush_params_from_mf(r), 4000.0, 0.06, math.radians(5.0))
    assert abs(outs[5].brush[1] - float(steady.Fy[0])) > 100.0        # still relaxing early on
    assert outs[-1].brush[0] == pytest.approx(float(steady.Fx[0]), rel=1e-10)
    assert outs[-1].brush[1] == pytest.approx(float(steady.Fy[0]), rel=1e-10)
    assert outs[-1].brush[5] == pytest.approx(float(steady.Mz[0]), rel=1e-10)
    # the lag follows sigma / Vx with the MF's relaxation length
    sigma_alpha = abs(float(r.sigmay[0]))
    tau_steps = sigma_alpha / 16.7 / 1e-3
    i = int(round(tau_steps))
    expected = math.tan(math.radians(5.0)) * (1 - math.exp(-i / tau_steps))
    assert math.tan(outs[i - 1].alpha_relaxed) == pytest.approx(expected, rel=1e-9)


def test_stamp_restart_rules(mf: MagicFormula) -> None:
    model = WheelModel(mf, max_gap_s=0.1)
    state = WheelState()
    a = WheelInput(Fz=4000.0, kappa=0.0, alpha=0.0, Vx=16.7)
    b = WheelInput(Fz=4000.0, kappa=0.1, alpha=0.05, Vx=16.7)
    assert step(model, state, a, 1000 * MS).restarted
    lagged = step(model, state, b, 1001 * MS)
    assert not lagged.restarted and 0.0 < lagged.kappa_relaxed < 0.1
    backwards = step(model, state, b, 999 * MS)
    assert backwards.restarted and backwards.kappa_relaxed == 0.1 and backwards.alpha_relaxed == pytest.approx(0.05)
    step(model, state, a, 1000 * MS)
    within = step(model, state, b, 1100 * MS)          # exactly max_gap: no restart
    assert not within.restarted and within.kappa_relaxed < 0.1
    step(model, state, a, 1101 * MS)
    gap = step(model, state, b, 1202 * MS)
    assert gap.restarted and gap.kappa_relaxed == 0.1
    duplicate = step(model, state, a, 1202 * MS)        # dt = 0: the state holds
    assert not duplicate.restarted and duplicate.kappa_relaxed == 0.1
    state.reset()
    assert step(model, state, a, 1203 * MS).restarted


def test_edge_inputs_stay_finite(mf: MagicFormula) -> None:
    model = WheelModel(mf, pacejka_transient=True)
    state = WheelState()
    for i, inp in enumerate([WheelInput(Fz=0.0, kappa=0.0, alpha=0.0, Vx=0.0),
                             WheelInput(Fz=4000.0, kappa=-1.0, alpha=0.1, Vx=0.0),
                             WheelInput(Fz=4000.0, kappa=-1.0, alpha=0.1, Vx=10.0),
                             WheelInput(Fz=-100.0, kappa=0.3, alpha=-0.3, Vx=-5.0),
                             WheelInput(Fz=4000.0, kappa=0.0, alpha=0.0, Vx=30.0)]):
        out = step(model, state, inp, i * MS)
        assert all(math.isfinite(v) for v in out.pacejka + out.brush), inp


def test_model_validation(mf: MagicFormula) -> None:
    with pytest.raises(ValueError, match="relaxation must be one of"):
        WheelModel(mf, relaxation="chord")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="relaxation_fade_speed"):
        WheelModel(mf, relaxation="nonlinear", relaxation_fade_speed=-1.0)
    with pytest.raises(ValueError, match="scalars"):
        WheelModel(mf, brush=BrushParams(cpx=np.ones(2), cpy=1.0, a=0.1, mu_x=1.0, mu_y=1.0))
    with pytest.raises(ValueError, match="brush must be"):
        WheelModel(mf, brush="linear")
    with pytest.raises(ValueError, match="relaxation_lengths"):
        WheelModel(mf, relaxation_lengths=(0.1, -1.0))
    with pytest.raises(ValueError, match="max_gap_s"):
        WheelModel(mf, max_gap_s=0.0)
    model = WheelModel(mf)
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.pacejka_transient = True  # type: ignore[misc]
    assert model.use_mode == 111
    with pytest.raises(ValueError, match="integer nanoseconds"):
        replay(model, {"Fz": [1.0], "kappa": [0.0], "alpha": [0.0]}, np.array([0.5]))
    with pytest.raises(ValueError, match="lack"):
        replay(model, {"Fz": [1.0], "kappa": [0.0]}, np.array([0]))
    with pytest.raises(ValueError, match="unknown"):
        replay(model, {"Fz": [1.0], "kappa": [0.0], "alpha": [0.0], "speed": [1.0]}, np.array([0]))
    empty = replay(model, {"Fz": [], "kappa": [], "alpha": []}, np.array([], dtype=np.int64))
    assert empty.pacejka.shape == (0, 6) and empty.brush.shape == (0, 6)


def test_from_tir_and_resources() -> None:
    model = WheelModel.from_tir(default_tir_path(), use_mode=211)
    assert model.use_mode == 211 and model.default_vx == pytest.approx(16.7)
    assert (package_share() / "package.xml").is_file()
    assert default_tir_path() == (package_share() / "config/tyres/PacejkaBook_Defaults.tir").resolve()


def test_step_equals_replay_with_omega_and_turn_slip(mf: MagicFormula) -> None:
    rng = np.random.default_rng(5)
    n = 300
    base = random_samples(rng, n)
    samples = [s._replace(omega=(1 + s.kappa) * s.Vx / 0.3 if i % 7 else None, phit=float(p))
               for i, (s, p) in enumerate(zip(base, rng.uniform(-0.05, 0.05, n), strict=True))]
    stamps = random_stamps(rng, n)
    model = WheelModel(MagicFormula(mf.tp, use_mode=112), pacejka_transient=True)
    stepped = run_steps(model, samples, stamps)
    replayed = replay(model, inputs_as_arrays(samples, model), stamps)
    fnomin = mf.tp["FNOMIN"]
    np.testing.assert_array_less(np.abs(replayed.pacejka - stepped["pacejka"]) / fnomin, 1e-11)
    np.testing.assert_array_less(np.abs(replayed.brush - stepped["brush"]) / fnomin, 1e-11)


def test_physics_demo_writes_its_plots(tmp_path, capsys) -> None:
    from tyre_node.demo.physics import run_physics_demo, step_steer

    folder = run_physics_demo(tmp_path / "demo")
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["fx_kappa.png", "fy_alpha.png", "mz_alpha.png", "step_steer.png"]
    for name in names:
        assert (folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "PacejkaBook_Defaults.tir" in printed and "4000" in printed
    # the step-steer trace is the shared evaluator's: relaxed tan(alpha') follows 1 - exp(-t Vx / sigma)
    mf = MagicFormula(read_tir(default_tir_path()))
    s = step_steer(mf, mf.tp)
    r = mf.evaluate_point(4000.0, 0.0, 0.0, 0.0, 0.0, 16.7, 220000.0)
    after = s["t"] >= 0.05
    # inputs are held at the newest sample over the step ending at it: the first sample of the
    # step has already relaxed over one 1 ms interval
    t = s["t"][after] - 0.05 + 1e-3
    np.testing.assert_allclose(np.tan(s["alpha_relaxed"][after]),
                               math.tan(math.radians(3.0)) * (1 - np.exp(-t * 16.7 / abs(r.sigmay))),
                               rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("relaxation", ["linear", "nonlinear"])
def test_the_node_parameter_selects_the_relaxation(relaxation: str) -> None:
    from tyre_node.core.models import build_physics
    from tyre_node.core.params import ConfigError, config_from_values

    physics = build_physics(config_from_values({"transient.relaxation": relaxation}), [], smoke_test=False)
    assert physics.wheel_model.relaxation == relaxation
    with pytest.raises(ConfigError, match="transient.relaxation"):
        config_from_values({"transient.relaxation": "chord"})


OFFSET_TIR = "audi__json__audi_Pac02Tire.tir"   # PHX1 != 0: Fx(kappa = 0) about +110 N at 4 kN


def test_the_centred_chord_keeps_sigma_kappa_where_fx_crosses_zero_beside_zero_slip() -> None:
    """Pacejka's chord sigma0 |F| / (K |kappa'|) assumes F(0) = 0. On a tyre with a zero-slip Fx the chord from
    the origin falls to the floor where Fx crosses zero (kappa' about -0.0012 here); the chord from F(0)
    (`physics.transient`, "centred chord") stays at its zero-slip value (1, or Gxa's share in combined slip)
    within the curvature of Fx."""
    from tyre_node.physics.transient import CHORD_SHARE_FLOOR, chord_share

    mf = MagicFormula(read_tir(package_share() / "config" / "tyres" / OFFSET_TIR))
    kappa = np.r_[np.linspace(-0.004, -1e-4, 40), np.linspace(1e-4, 0.004, 40)]
    for alpha in (0.0, 0.03):
        r = mf.evaluate(4000.0, kappa, alpha, 0.0, 0.0, 20.0, outputs=("Fx", "Kxk"))
        f0 = mf.evaluate(4000.0, 0.0, alpha, 0.0, 0.0, 20.0, outputs=("Fx",)).Fx
        assert abs(f0) > 50.0                                     # the tyre has a zero-slip force
        centred = chord_share(r.Fx, r.Kxk, kappa, f0)
        slope_share = np.gradient(r.Fx, kappa)[[39, 40]].mean() / r.Kxk[0]   # dFx/dkappa at 0 over K
        assert np.abs(centred - slope_share).max() < 0.03, (alpha, slope_share, centred.min(), centred.max())
        assert slope_share > 0.8
        assert chord_share(r.Fx, r.Kxk, kappa).min() < 2 * CHORD_SHARE_FLOOR   # from the origin: collapsed


def test_step_equals_replay_on_a_tyre_with_a_zero_slip_force() -> None:
    rng = np.random.default_rng(7)
    n = 1500
    samples, stamps = random_samples(rng, n), random_stamps(rng, n)
    model = WheelModel(MagicFormula(read_tir(package_share() / "config" / "tyres" / OFFSET_TIR)),
                       relaxation="nonlinear")
    stepped = run_steps(model, samples, stamps)
    replayed = replay(model, inputs_as_arrays(samples, model), stamps)
    np.testing.assert_allclose(replayed.kappa_relaxed, stepped["kappa"], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(replayed.alpha_relaxed, stepped["alpha"], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_less(np.abs(replayed.pacejka - stepped["pacejka"]) / 4000.0, 1e-11)
