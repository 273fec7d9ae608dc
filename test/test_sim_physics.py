"""Physics sanity of the embedded vehicle simulator (pure numpy, no ROS).

References are closed forms and the plant tyre itself, never the simulator's own output:
- steady circle: lateral acceleration = V^2/R (R the circle the driver holds, and the local
  curvature of the driven path), and the linear bicycle model's understeer gradient
  K = m/L (b/C_f - a/C_r) from the MF cornering stiffness at the static loads;
- loads: the four wheel loads sum to the weight (no aero lift); the transfer follows the
  quasi-static moment balance h*sum(Fx)/L;
- braking: deceleration <= mu*g + drag/m, mu the plant's peak friction found by a slip sweep;
- ISO-W signs: braking kappa < 0 and Fx < 0, traction kappa > 0 and Fx > 0, a left turn gives
  alpha < 0 and Fy > 0 on the front wheels (the .tir's PKY1 < 0), camber signs;
- determinism, sample timing, the ideal plant equals the steady MF at the published state,
  the sensor noise has the configured statistics.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.sim import MANEUVERS, PlantConfig, VehicleParams, describe_maneuvers, simulate
from tyre_node.sim.maneuvers import RandomExcitation
from tyre_node.sim.plant import DEFAULT_NOISE_STD, TyrePlant, default_tir_path
from tyre_node.sim.vehicle import aero_drag, inclination_angles, wheel_loads

G = 9.81
P = VehicleParams()


@pytest.fixture(scope="module")
def circle():
    """Left-hand 40 m circle, speed ramp 8 -> 14 m/s (ay 1.6 -> 4.9 m/s^2)."""
    return simulate("steady_circle", duration=12.0, rate=50.0, seed=0,
                    params={"radius": 40.0, "initial_speed": 8.0, "acceleration": 0.5})


@pytest.fixture(scope="module")
def braking():
    return simulate("braking", duration=5.0, rate=100.0, seed=0)


def plant_peak_mu(loads: np.ndarray, road_mu: float = 1.0) -> float:
    """Largest |Fx|/Fz of the default plant tyre over a dense slip sweep at the given loads."""
    plant = TyrePlant(PlantConfig(), n_wheels=1)
    kappa = np.linspace(-1.0, 1.0, 2001)
    best = 0.0
    for fz in np.unique(np.round(loads, -1)):
        res = plant.mf.evaluate(np.full_like(kappa, fz), kappa, np.zeros_like(kappa), gamma=0.0,
                                Vx=np.full_like(kappa, 20.0), road_friction=road_mu)
        best = max(best, float(np.max(np.abs(res.Fx)) / fz))
    return best


def test_steady_circle_lateral_acceleration_equals_v2_over_r(circle):
    """|a_n - V^2/R| <= 2 % (R = the 40 m circle) once settled; path curvature agrees to 0.3 %."""
    v = circle.vehicle
    settled = circle.t >= 5.0
    speed = v["speed"][settled]
    a_normal = (-v["ax"] * v["v"] + v["ay"] * v["u"])[settled] / speed   # acceleration along the path normal
    assert np.max(np.abs(a_normal / (speed ** 2 / 40.0) - 1)) < 0.02
    assert np.max(np.abs(v["ay"][settled] / (speed ** 2 / 40.0) - 1)) < 0.02
    # the driven path's own curvature (central differences of the road-frame positions)
    dt = circle.t[1] - circle.t[0]
    x, y = v["x"], v["y"]
    dx, dy = np.gradient(x, dt), np.gradient(y, dt)
    ddx, ddy = np.gradient(dx, dt), np.gradient(dy, dt)
    curvature = (dx * ddy - dy * ddx) / (dx ** 2 + dy ** 2) ** 1.5
    inner = settled & (np.arange(len(x)) > 2) & (np.arange(len(x)) < len(x) - 3)
    ratio = a_normal[inner[settled]] / (v["speed"][inner] ** 2 * curvature[inner])
    assert np.max(np.abs(ratio - 1)) < 0.003
    # the circle really is a circle of 40 m about (0, 40)
    radius = np.hypot(x[settled], y[settled] - 40.0)
    assert np.max(np.abs(radius - 40.0)) < 0.4


def test_steady_circle_matches_the_linear_bicycle_model():
    """Steady cornering against the textbook bicycle model (Gillespie ch. 6), at low ay.

    Everything the textbook model leaves out is switched off: load transfer and camber
    (cg_height 0, no camber), the aligning moment (plant LTR = LRES = 0) and the steered drive
    force (rear-wheel drive). Then, with R = 100 m:
    - yaw and lateral balance split the lateral force b/L front, a/L rear: within 2 %;
    - kinematics: delta - L r/u = |alpha_f| - |alpha_r| (axle means) within 2e-4 rad, and
      delta - L r/u -> 0 as ay -> 0 (the Ackermann angle) within 2e-4 rad (0.7 % of delta: the
      speed ramp keeps the turn slightly short of steady);
    - understeer gradient K = m/L (b/Cf - a/Cr) with the plant's 2|Kya| at the static loads:
      positive and within 30 %. K is a small difference of two large terms (a 1 % change in
      one axle's stiffness moves it ~15 %), so only this loose bound is meaningful.
    """
    vehicle = dataclasses.replace(P, cg_height=0.0, roll_axis_height=0.0, static_camber_front=0.0,
                                  static_camber_rear=0.0, roll_camber_gain_front=0.0, roll_camber_gain_rear=0.0,
                                  drive_front_share=0.0)
    plant = PlantConfig(scaling={"LKY": 0.88, "LTR": 0.0, "LRES": 0.0}, noise_std=(0.0,) * 6)
    run = simulate("steady_circle", duration=12.0, rate=50.0, vehicle=vehicle, plant=plant,
                   params={"radius": 100.0, "initial_speed": 8.0, "acceleration": 0.4})
    v = run.vehicle
    sel = run.t >= 5.0
    ay = v["ay"][sel]
    delta = v["steer"][sel]
    fx, fy = run.force("Fx", clean=True)[sel], run.force("Fy", clean=True)[sel]
    front_lateral = (fy[:, 0] + fy[:, 1]) * np.cos(delta) + (fx[:, 0] + fx[:, 1]) * np.sin(delta)
    rear_lateral = fy[:, 2] + fy[:, 3]
    L, a, b, m = vehicle.wheelbase, vehicle.cg_to_front, vehicle.cg_to_rear, vehicle.mass
    np.testing.assert_allclose(front_lateral, m * ay * b / L, rtol=0.02)
    np.testing.assert_allclose(rear_lateral, m * ay * a / L, rtol=0.02)
    alpha = np.abs(run.channel("slip_angle")[sel])
    steer_excess = delta - L * v["r"][sel] / v["u"][sel]
    np.testing.assert_allclose(steer_excess, alpha[:, :2].mean(axis=1) - alpha[:, 2:].mean(axis=1), atol=2e-4)
    slope, intercept = np.polyfit(ay, steer_excess, 1)
    assert abs(intercept) < 2e-4
    mf = TyrePlant(plant, n_wheels=1).mf
    fz_f, fz_r = vehicle.static_loads()[[0, 2]]
    c_f, c_r = (2 * abs(float(mf.evaluate(fz, 0.0, 0.0, Vx=10.0).Kya)) for fz in (fz_f, fz_r))
    k_us = m / L * (b / c_f - a / c_r)
    assert k_us > 0 and slope > 0, "the default car understeers"
    assert slope == pytest.approx(k_us, rel=0.30)


def test_wheel_loads_sum_to_weight_and_transfer_follows_moment_balance(circle, braking):
    for run in (circle, braking):
        fz = run.channel("vertical_load")
        assert fz.min() > 0, "premise: no wheel lifts off"
        np.testing.assert_allclose(fz.sum(axis=1), P.mass * G, rtol=1e-12)
    # left turn: the outer (right) wheels carry more
    fz = circle.channel("vertical_load")[circle.t > 10]
    assert np.all(fz[:, 1] > fz[:, 0]) and np.all(fz[:, 3] > fz[:, 2])
    # braking, steady deceleration: front axle gains h*|sum Fx|/L exactly (closed form, with the lag settled)
    fz_b = braking.channel("vertical_load")
    fx_sum = braking.force("Fx", clean=True).sum(axis=1)
    steady = (braking.t > 2.0) & (braking.t < 3.0)
    gain = (fz_b[:, 0] + fz_b[:, 1] - P.static_loads()[:2].sum())[steady]
    expected = (-P.cg_height * fx_sum / P.wheelbase)[steady]
    np.testing.assert_allclose(gain, expected, rtol=0.02)
    direct = wheel_loads(P, -20_000.0, 0.0)
    assert direct[:2].sum() - P.static_loads()[:2].sum() == pytest.approx(P.cg_height * 20_000 / P.wheelbase)


def test_braking_deceleration_at_most_mu_g(braking):
    fz = braking.channel("vertical_load")
    mu = plant_peak_mu(fz.ravel())
    decel = -braking.vehicle["ax"]
    drag = aero_drag(P, braking.vehicle["u"]) / P.mass
    assert np.all(decel <= mu * G + drag + 1e-9)
    assert decel.max() > 0.8 * mu * G, "the manoeuvre must actually brake hard"
    # wet road: the friction map scales mu by 0.7
    wet = simulate("braking", duration=3.0, rate=100.0, seed=0, road_name="wet")
    decel_wet = -wet.vehicle["ax"]
    drag_wet = aero_drag(P, wet.vehicle["u"]) / P.mass
    assert np.all(decel_wet <= 0.7 * mu * G + drag_wet + 1e-9)
    assert decel_wet.max() > 0.8 * 0.7 * mu * G


def test_iso_w_signs_braking_traction_and_cornering(braking, circle):
    braking_phase = (braking.t > 1.5) & (braking.vehicle["speed"] > 5.0)
    kappa, fx = braking.channel("slip_ratio")[braking_phase], braking.force("Fx", clean=True)[braking_phase]
    assert np.all(kappa < 0) and np.all(fx < 0)
    assert kappa.min() < -0.5, "brake torque past the peak must lock wheels (large slip)"
    launch = simulate("acceleration", duration=3.0, rate=100.0)
    go = launch.t > 1.0
    kappa_f, fx_f = launch.channel("slip_ratio")[go, :2], launch.force("Fx", clean=True)[go, :2]
    assert np.all(kappa_f > 0) and np.all(fx_f > 0)          # front-wheel drive
    assert kappa_f.max() > 0.3, "full throttle must spin the driven wheels up to large slip"
    assert np.all(launch.vehicle["ax"][go] > 0)
    # left turn: front slip angles negative, lateral forces positive (toward the centre, +y left);
    # the .tir's PKY1 < 0 is what makes alpha and Fy opposite in sign
    assert read_tir(default_tir_path())["PKY1"] < 0
    turn = circle.t > 6
    alpha, fy = circle.channel("slip_angle")[turn], circle.force("Fy", clean=True)[turn]
    assert np.all(alpha[:, :2] < 0) and np.all(fy[:, :2] > 0)
    assert np.all(circle.vehicle["r"][turn] > 0) and np.all(circle.vehicle["ay"][turn] > 0)
    # camber: negative automotive camber is +gamma (top leans right) on a left wheel, -gamma on a right one;
    # a left turn rolls the body right, which adds +gamma on every wheel
    gamma0 = inclination_angles(P, 0.0)
    assert gamma0[0] > 0 > gamma0[1] and gamma0[2] > 0 > gamma0[3]
    gamma = circle.channel("inclination_angle")[turn]
    assert np.all(gamma > gamma0)


def test_right_turn_mirrors_left_turn():
    left = simulate("step_steer", duration=2.5, rate=50.0, params={"steer_deg": 30.0, "t_step": 0.5},
                    plant=PlantConfig.ideal())
    right = simulate("step_steer", duration=2.5, rate=50.0, params={"steer_deg": -30.0, "t_step": 0.5},
                     plant=PlantConfig.ideal())
    # the plant tyre is not exactly symmetric (camber terms meet static camber), so compare loosely
    np.testing.assert_allclose(right.vehicle["ay"], -left.vehicle["ay"], atol=0.05 * np.abs(left.vehicle["ay"]).max())
    assert left.vehicle["ay"][-1] > 3.0 and right.vehicle["ay"][-1] < -3.0


@pytest.fixture(scope="module")
def random_run():
    return simulate("random", duration=12.0, rate=50.0, seed=3)


def test_same_seed_same_output_and_different_seed_differs(random_run):
    again = simulate("random", duration=3.0, rate=50.0, seed=3)       # a run is a prefix of a longer one
    other = simulate("random", duration=3.0, rate=50.0, seed=4)
    n = len(again)
    np.testing.assert_array_equal(again.states, random_run.states[:n])
    np.testing.assert_array_equal(again.reference, random_run.reference[:n])
    np.testing.assert_array_equal(again.t, random_run.t[:n])
    assert not np.array_equal(again.states, other.states)
    assert not np.array_equal(again.reference, other.reference)
    assert again.meta["seed"] == 3 and {k: v for k, v in again.meta.items() if k != "seed"} == \
        {k: v for k, v in other.meta.items() if k != "seed"}


def test_sample_times_channels_and_finiteness_of_every_maneuver():
    for name in MANEUVERS:
        run = simulate(name, duration=0.5, rate=40.0, seed=1)
        assert len(run) == 20
        np.testing.assert_allclose(run.t, np.arange(20) / 40.0, rtol=0, atol=1e-12)
        assert run.channels == ("slip_ratio", "slip_angle", "vertical_load", "inclination_angle",
                                "longitudinal_speed", "road_friction", "angular_speed", "pressure")
        assert np.all(np.isfinite(run.states)) and np.all(np.isfinite(run.reference)), name
    lines = describe_maneuvers()
    assert len(lines) == len(MANEUVERS) and all(line.split()[0] in MANEUVERS for line in lines)


def test_random_driver_steers_at_a_hands_rate_and_still_catches_the_slide():
    # seed 19 on dry reaches the spin guard; its on/off catch used to toggle the steering by up to
    # 7.5 rad between integration steps (and a new segment jumped it by 2 rad)
    run = simulate("random", duration=8.0, rate=100.0, seed=19, road_name="dry", internal_rate=500.0)
    sideslip = np.abs(run.vehicle["sideslip"])
    steer_rate = np.abs(np.diff(run.vehicle["steer_sw"])) * 100.0   # rad/s between samples
    assert steer_rate.max() <= RandomExcitation.max_steer_rate + 1e-9
    assert (sideslip > RandomExcitation.spin_guard).any()           # the catch is exercised ...
    assert sideslip.max() < 0.3                                      # ... and still holds the slide
    # the brake pedal moves at a foot's rate too (the pulses were steps of up to 4.3 kN m per sample)
    brake_rate = np.abs(np.diff(run.vehicle["brake_torque"])) * 100.0
    assert 0 < brake_rate.max() <= VehicleParams().max_brake_torque / RandomExcitation.pedal_time + 1e-6


def test_rev_limiter_fades_the_drive_instead_of_switching_it():
    # full throttle on snow spins the driven wheels up to the rev limit; a cut there switched the
    # drive between 0 and full at every other integration step (2.4 kN m between samples)
    run = simulate("acceleration", duration=4.0, rate=100.0, seed=9, road_name="snow", internal_rate=500.0)
    drive = run.vehicle["drive_torque"]
    assert drive.max() > 0.7 * VehicleParams().max_drive_torque
    assert np.abs(np.diff(drive)).max() < 0.5 * VehicleParams().max_drive_torque
    assert run.channel("slip_ratio")[:, :2].max() > 0.5                # the wheels do spin, at the limit


def test_sine_with_dwell_follows_the_standard_profile():
    run = simulate("sine_with_dwell", duration=4.5, rate=100.0, seed=0)
    sw = np.degrees(run.vehicle["steer_sw"])
    t = run.t
    quarter = 1 / (4 * 0.7)
    peak = (t > 1.0 + 3 * quarter + 0.02) & (t < 1.0 + 3 * quarter + 0.5 - 0.02)
    assert np.all(sw[peak] == pytest.approx(-90.0))                        # the 0.5 s dwell at -A
    assert sw[np.argmin(np.abs(t - (1.0 + quarter)))] == pytest.approx(90.0, abs=1.0)   # first peak +A
    assert np.all(sw[t > 1.0 + 4 * quarter + 0.5 + 0.01] == 0.0)
    ay = run.vehicle["ay"]
    assert ay.max() > 4.0 and ay.min() < -4.0
    assert np.all(np.isfinite(run.states)) and np.all(run.vehicle["u"] > 0)


def test_random_excitation_covers_the_operating_range(random_run):
    run = random_run
    kappa, alpha = run.channel("slip_ratio"), run.channel("slip_angle")
    speed = run.vehicle["speed"]
    assert np.all(np.isfinite(run.states))
    assert run.vehicle["brake_torque"].max() > 1000 and run.vehicle["drive_torque"].max() > 1000
    assert kappa.min() < -0.03 and kappa.max() > 0.02
    assert np.abs(alpha).max() > math.radians(3)
    assert speed.max() - speed.min() > 5.0
    assert np.all(speed > 2.0)


def test_ideal_plant_reference_is_the_steady_mf_at_the_published_state():
    run = simulate("slalom", duration=2.0, rate=50.0, plant=PlantConfig.ideal(), params={"t_start": 0.2})
    mf = MagicFormula(read_tir(default_tir_path()), use_mode=111)
    st = {c: run.channel(c).ravel() for c in run.channels}
    res = mf.evaluate(st["vertical_load"], st["slip_ratio"], st["slip_angle"], gamma=st["inclination_angle"],
                      Vx=st["longitudinal_speed"], P=st["pressure"], omega=st["angular_speed"],
                      road_friction=st["road_friction"])
    for i, name in enumerate(("Fx", "Fy", "Fz", "Mx", "My", "Mz")):
        np.testing.assert_allclose(run.reference[:, :, i].ravel(), np.asarray(getattr(res, name)).ravel(),
                                   rtol=1e-9, atol=1e-9, err_msg=name)


def test_default_plant_differs_from_the_node_tyre_and_noise_has_its_statistics():
    run = simulate("slalom", duration=4.0, rate=100.0, seed=2, params={"t_start": 0.2})
    noise = run.reference - run.reference_clean
    flat = noise.reshape(-1, 6)
    n = flat.shape[0]
    np.testing.assert_allclose(flat.std(axis=0), DEFAULT_NOISE_STD, rtol=0.08)   # 1600 samples: 4 sigma ~ 7 %
    assert np.all(np.abs(flat.mean(axis=0)) < 4 * np.asarray(DEFAULT_NOISE_STD) / math.sqrt(n))
    mf = MagicFormula(read_tir(default_tir_path()), use_mode=111)
    st = {c: run.channel(c).ravel() for c in run.channels}
    node_fy = np.asarray(mf.evaluate(st["vertical_load"], st["slip_ratio"], st["slip_angle"],
                                     gamma=st["inclination_angle"], Vx=st["longitudinal_speed"], P=st["pressure"],
                                     omega=st["angular_speed"], road_friction=st["road_friction"]).Fy).ravel()
    real_fy = run.force("Fy", clean=True).ravel()
    rel = np.sqrt(np.mean((node_fy - real_fy) ** 2)) / np.abs(real_fy).max()
    assert rel > 0.03, "the real tyre must differ measurably from the node's (scaling + relaxation)"


def test_mu_split_braking_yaws_toward_the_high_friction_side():
    held = simulate("mu_split_braking", duration=2.2, rate=100.0,
                    params={"countersteer_gain": 0.0, "heading_gain": 0.0})
    mu = held.channel("road_friction")
    assert np.all(mu[:, [0, 2]] == 1.0) and np.all(mu[:, [1, 3]] == 0.3)
    kappa = held.channel("slip_ratio")[(held.t > 1.5) & (held.t < 1.8)]
    assert np.all(kappa[:, [1, 3]] < -0.9) and np.all(kappa[:, [0, 2]] > -0.1)   # only the icy side locks
    late = held.t > 1.5
    assert np.all(held.vehicle["psi"][late] > 0) and np.all(held.vehicle["r"][late] > 0), \
        "more braking force on the left pulls the car left"
    steered = simulate("mu_split_braking", duration=2.2, rate=100.0)
    assert np.abs(steered.vehicle["psi"]).max() < 0.5 * held.vehicle["psi"].max()   # the driver catches it
    assert np.all(steered.vehicle["steer"][steered.t > 1.5] < 0)                    # by steering right


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="unknown manoeuvre"):
        simulate("drift", duration=1.0)
    with pytest.raises(ValueError, match="no parameter"):
        simulate("slalom", duration=1.0, params={"speed": 3})
    with pytest.raises(ValueError, match="unknown road"):
        simulate("slalom", duration=1.0, road_name="gravel")
    with pytest.raises(ValueError):
        simulate("slalom", duration=-1.0)
    with pytest.raises(ValueError):
        PlantConfig(noise_std=(1.0, 2.0))
