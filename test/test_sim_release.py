"""Issue 16 item 4: a locked wheel released at low speed rolls again without ringing.

The plant's relaxation-length model has the time constant sigma_kappa/|Vx|, which grows without bound
as the car slows while the wheel's does not: released from a lock at about 2 m/s, the wheel used to
overshoot to a slip ratio of +1.5 (spinning at 2.5x the rolling speed) and ring for several cycles,
driving the reference Fx to +2 kN in a braking run. The low-speed slip model (`plant.py`,
`relaxation_fade_speed`) fades sigma_kappa out below 5 m/s. Measured on the default 1 kHz simulation,
after the pedal release, per wheel: the largest swing that is part of three successive alternating
swings between local extrema (a ring; a single overshoot-and-return is two swings) must stay below
    kappa 0.02,  omega 0.5 rad/s,  Fx 400 N.
The Fx bound leaves room for physics: a free-rolling wheel decelerating with the car at ~1 g needs
Fx = I*domega/dt / Rl of 110-250 N, which flips sign when the other axle's wheels unlock.
The same measure on the old model (fade off) shows the ringing, so the test can fail.
"""
import numpy as np
import pytest

from tyre_node.physics.transient import low_speed_share_point
from tyre_node.sim.integrator import simulate
from tyre_node.sim.plant import PlantConfig

AMPLITUDE = {"slip_ratio": 0.02, "angular_speed": 0.5, "Fx": 400.0}


def ring_amplitude(x: np.ndarray) -> float:
    """The largest swing that is the smallest of three successive alternating swings between the
    extrema of x (0 when x has fewer than three swings)."""
    x = np.asarray(x, float)
    x = x[np.r_[True, np.diff(x) != 0]]
    d = np.diff(x)
    extrema = np.r_[0, np.flatnonzero(np.sign(d[1:]) != np.sign(d[:-1])) + 1, len(x) - 1]
    swings = np.abs(np.diff(x[extrema]))
    if len(swings) < 3:
        return 0.0
    return float(np.max(np.minimum(np.minimum(swings[2:], swings[1:-1]), swings[:-2])))


def after_release(maneuver: str, road: str, plant: PlantConfig) -> dict[str, float]:
    r = simulate(maneuver, rate=1000.0, seed=3, road_name=road, plant=plant)
    released = np.argmax((r.t > 1.0) & (r.vehicle["speed"] < 5.0))   # the manoeuvres release below 5 m/s
    signals = {"slip_ratio": r.channel("slip_ratio"), "angular_speed": r.channel("angular_speed"),
               "Fx": r.force("Fx", clean=True)}
    return {name: max(ring_amplitude(x[released:, w]) for w in range(4)) for name, x in signals.items()}


def test_ring_amplitude_counts_rings_not_single_overshoots():
    t = np.linspace(0, 1, 1001)
    assert ring_amplitude(np.tanh(10 * t)) == 0.0                            # monotone
    assert ring_amplitude(np.r_[np.linspace(0, 2, 50), np.linspace(2, 1, 50)]) == 0.0   # one overshoot
    ring = 1 - np.exp(-3 * t) * np.cos(40 * t)
    assert ring_amplitude(ring) > 1.0                                        # a damped ring: swings ~2, 1.8, ...


def test_the_share_of_the_relaxation_length_fades_smoothly():
    v = np.linspace(0, 6, 601)
    share = np.array([low_speed_share_point(x, 5.0) for x in v])
    assert share[0] == 0 and share[v <= 2.5].max() == 0 and np.all(share[v >= 5] == 1)
    assert np.all(np.diff(share) >= 0)
    assert low_speed_share_point(3.75, 5.0) == pytest.approx(0.5)
    assert low_speed_share_point(-4.0, 5.0) == low_speed_share_point(4.0, 5.0)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("maneuver,road", [("braking", "dry"), ("mu_split_braking", "mu_split")])
def test_no_ringing_after_brake_release(maneuver, road):
    got = after_release(maneuver, road, PlantConfig())
    for name, limit in AMPLITUDE.items():
        assert got[name] < limit, (name, got)


@pytest.mark.timeout(120)
def test_the_old_model_rang():
    got = after_release("braking", "dry", PlantConfig(relaxation_fade_speed=0.0))
    assert got["slip_ratio"] > 5 * AMPLITUDE["slip_ratio"] and got["Fx"] > 3 * AMPLITUDE["Fx"], got


def _slalom_kappa(tir: str, internal_rate: float) -> np.ndarray:
    from tyre_node.resources import package_share

    plant = PlantConfig(tir_path=str(package_share() / "config" / "tyres" / tir), scaling={})
    return simulate("slalom", duration=4.0, rate=100.0, seed=5, road_name="wet", plant=plant,
                    internal_rate=internal_rate).channel("slip_ratio")


def _sample_to_sample(kappa: np.ndarray) -> float:
    """RMS change of kappa from one 100 Hz sample to the next: a limit cycle's signature."""
    return float(np.sqrt(np.mean(np.diff(kappa, axis=0) ** 2)))


# tyres with a zero-slip Fx (rolling resistance, PHX1/PVX1): about -50 N and +110 N at 4 kN
WITH_ZERO_SLIP_FX = ("audi__json__audi_Pac02Tire.tir", "MagicFormula61_Paramerters.tir")


@pytest.mark.timeout(300)
@pytest.mark.parametrize("tir", WITH_ZERO_SLIP_FX)
def test_a_tyre_with_a_zero_slip_force_does_not_ring_at_constant_speed(tir):
    """The plant's sigma_kappa takes the chord from the force at zero slip (`physics.transient`, "centred
    chord"). From the origin, the chord fell to the floor where Fx crosses zero beside kappa' = 0, the relaxed
    slip jumped to the input, and these two tyres fell into a sample-to-sample slip limit cycle in a 16.6 m/s
    wet slalom: max |kappa| 0.069 and 0.137 at the medium suite's 500 Hz against 0.006 and 0.004 at 4000 Hz
    (docs/FUSION.md, "Out of the suite"). Now 500 and 1000 Hz agree with 4000 Hz within 0.002, and the RMS
    change from sample to sample (0.0005 at 4000 Hz) within 25 %."""
    fine = _slalom_kappa(tir, 4000.0)
    for rate in (500.0, 1000.0):
        kappa = _slalom_kappa(tir, rate)
        assert abs(np.abs(kappa).max() - np.abs(fine).max()) < 0.002, (tir, rate, np.abs(kappa).max())
        assert _sample_to_sample(kappa) < 1.25 * _sample_to_sample(fine), (tir, rate)


@pytest.mark.timeout(300)
def test_with_the_chord_from_the_origin_the_slalom_rang(monkeypatch):
    import tyre_node.sim.plant as plant

    from_origin = plant.chord_share_point
    monkeypatch.setattr(plant, "chord_share_point", lambda force, stiffness, slip, _=0.0: from_origin(
        force, stiffness, slip))
    kappa = _slalom_kappa(WITH_ZERO_SLIP_FX[1], 500.0)
    assert np.abs(kappa).max() > 0.05 and _sample_to_sample(kappa) > 5 * 0.0005, _sample_to_sample(kappa)


@pytest.mark.timeout(300)
def test_the_suites_integration_rate_has_converged_the_braking_reference():
    """`fusion.evaluate.CONVERGED_RATE`: the reference Fx of a braking run (lock and release on dry) converges at
    second order in the step, and at the suite's rate it is within a quarter of the plant's 25 N noise of the
    16 kHz solution (measured 46 / 14 / 3.5 N at 1 / 2 / 4 kHz)."""
    from tyre_node.fusion.evaluate import CONVERGED_RATE

    def fx(rate: float) -> np.ndarray:
        return simulate("braking", rate=100.0, duration=4.0, seed=3, road_name="dry", plant=PlantConfig(),
                        internal_rate=rate).force("Fx", clean=True)

    fine = fx(4 * CONVERGED_RATE)
    error = {rate: float(np.sqrt(np.mean((fx(rate) - fine) ** 2))) for rate in (1000.0, 2000.0, CONVERGED_RATE)}
    assert error[CONVERGED_RATE] < 25.0 / 4, error
    assert error[1000.0] > 2.5 * error[2000.0] > 2.5 ** 2 * error[CONVERGED_RATE], error
