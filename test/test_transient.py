"""Relaxation-length slip dynamics: exact step response, steady state, standstill, and the
sequence (scan) form against stepping."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tyre_node.physics.transient import SlipRelaxation, decay, linear_scan, relax_point, relax_sequence


def test_step_response_has_time_constant_sigma_over_speed() -> None:
    sigma, vx, dt = 0.4, 20.0, 1e-3          # tau = 20 ms
    relax = SlipRelaxation(1)
    relax.step(0.0, 0.0, vx, dt, sigma, sigma)          # start steady at zero slip
    kappa_step, alpha_step = 0.05, math.radians(4.0)
    t = np.arange(1, 101) * dt
    out_k, out_a = [], []
    for _ in t:
        k, a = relax.step(kappa_step, alpha_step, vx, dt, sigma, sigma)
        out_k.append(k[0])
        out_a.append(a[0])
    expected = 1.0 - np.exp(-t * vx / sigma)                # closed-form first-order response
    np.testing.assert_allclose(np.array(out_k), kappa_step * expected, rtol=1e-12)
    np.testing.assert_allclose(np.tan(out_a), math.tan(alpha_step) * expected, rtol=1e-12)
    # one time constant in: 63.2 % of the step
    tau_index = int(round(sigma / vx / dt)) - 1
    assert out_k[tau_index] / kappa_step == pytest.approx(1 - math.exp(-1), rel=1e-12)


def test_any_step_size_is_exact_and_stable() -> None:
    """One big step equals many small ones (exact discretisation), even for dt >> tau."""
    for dt_total in (1e-4, 0.02, 5.0):
        coarse = SlipRelaxation(1)
        fine = SlipRelaxation(1)
        for r in (coarse, fine):
            r.step(0.0, 0.0, 15.0, 0.0, 0.3, 0.5)
        coarse.step(0.1, 0.1, 15.0, dt_total, 0.3, 0.5)
        for _ in range(1000):
            fine.step(0.1, 0.1, 15.0, dt_total / 1000, 0.3, 0.5)
        np.testing.assert_allclose(coarse.kappa, fine.kappa, rtol=1e-11, atol=1e-15)
        np.testing.assert_allclose(coarse.tan_alpha, fine.tan_alpha, rtol=1e-11, atol=1e-15)
        assert 0.0 <= coarse.kappa[0] <= 0.1


def test_steady_state_equals_input() -> None:
    relax = SlipRelaxation(3)
    relax.step(0.0, 0.0, 10.0, 0.01, 0.3, 0.3)
    target_k = np.array([0.1, -0.3, 0.0])
    target_a = np.radians([5.0, -12.0, 80.0])
    for _ in range(200):
        k, a = relax.step(target_k, target_a, 10.0, 0.01, 0.3, 0.3)
    np.testing.assert_allclose(k, target_k, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(a, target_a, rtol=1e-13)


def test_first_step_starts_steady_and_reset_restarts() -> None:
    relax = SlipRelaxation(2)
    k, a = relax.step([0.2, -0.1], [0.1, 0.0], 10.0, 0.01, 0.3, 0.3)
    np.testing.assert_allclose(k, [0.2, -0.1])
    np.testing.assert_allclose(a, [0.1, 0.0], rtol=1e-15)
    k, _ = relax.step([0.0, 0.0], 0.0, 10.0, 0.01, 0.3, 0.3)
    assert 0.0 < k[0] < 0.2
    relax.reset(1)
    k, _ = relax.step([0.0, 0.5], 0.0, 10.0, 0.01, 0.3, 0.3)
    assert k[1] == 0.5 and 0.0 < k[0] < 0.2
    relax.reset()
    k, _ = relax.step([0.7, 0.7], 0.0, 10.0, 0.01, 0.3, 0.3)
    np.testing.assert_array_equal(k, 0.7)


def test_standstill_freezes_state_without_nan() -> None:
    relax = SlipRelaxation(2)
    relax.step([0.1, 0.2], [0.05, 0.05], 10.0, 0.01, 0.3, 0.3)
    for dt in (0.0, 0.01, 1e6):
        k, a = relax.step([0.9, -0.9], [0.5, -0.5], [0.0, -0.0], dt, 0.3, 0.3)
        np.testing.assert_array_equal(k, [0.1, 0.2])
        assert np.all(np.isfinite(a))
    # zero relaxation length: no lag, even at standstill (no 0/0)
    k, a = relax.step([0.9, -0.9], [0.5, -0.5], 0.0, 0.01, 0.0, 0.0)
    np.testing.assert_array_equal(k, [0.9, -0.9])
    np.testing.assert_allclose(a, [0.5, -0.5], rtol=1e-15)


def test_reverse_speed_relaxes_with_abs_vx() -> None:
    fwd, rev = SlipRelaxation(1), SlipRelaxation(1)
    for r, vx in ((fwd, 12.0), (rev, -12.0)):
        r.step(0.0, 0.0, vx, 0.01, 0.3, 0.3)
        r.step(0.1, 0.1, vx, 0.01, 0.3, 0.3)
    np.testing.assert_array_equal(fwd.kappa, rev.kappa)


def test_negative_dt_is_refused() -> None:
    with pytest.raises(ValueError, match="time steps"):
        SlipRelaxation(1).step(0.0, 0.0, 10.0, -0.01, 0.3, 0.3)
    with pytest.raises(ValueError, match="time steps"):
        relax_sequence([0.0, 0.1], [0.0, 0.0], 10.0, [0.0, float("nan")], 0.3, 0.3)


def test_decay_limits() -> None:
    e, r = decay([0.0, 10.0, 10.0, 1e300], [0.1, 0.0, 0.1, 1.0], [0.3, 0.3, 0.0, 1e-300])
    np.testing.assert_array_equal(e, [1.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(r, [0.0, 0.0, 1.0, 1.0])


def random_series(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return dict(kappa=np.cumsum(rng.normal(0, 0.01, n)), alpha=np.clip(np.cumsum(rng.normal(0, 0.01, n)), -1.2, 1.2),
                Vx=np.abs(rng.normal(15, 8, n)) * (rng.random(n) > 0.05),
                dt=rng.exponential(2e-3, n), sigma_kappa=rng.uniform(0.0, 0.5, n),
                sigma_alpha=rng.uniform(0.05, 0.8, n))


@pytest.mark.parametrize("n", [1, 2, 255, 256, 257, 70_000])
def test_sequence_form_equals_step_form(n: int) -> None:
    rng = np.random.default_rng(n)
    s = random_series(rng, n)
    restart = rng.random(n) < 0.01
    seq_k, seq_a = relax_sequence(**s, restart=restart)
    relax = SlipRelaxation(1)
    step_k, step_a = np.empty(n), np.empty(n)
    for i in range(n):
        if restart[i]:
            relax.reset()
        k, a = relax.step(s["kappa"][i], s["alpha"][i], s["Vx"][i], s["dt"][i],
                          s["sigma_kappa"][i], s["sigma_alpha"][i])
        step_k[i], step_a[i] = k[0], a[0]
        if n > 5000 and i > 3000:
            break
    m = i + 1
    # same equations; the scan only reorders the multiplications: agreement to rounding
    np.testing.assert_allclose(seq_k[:m], step_k[:m], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(seq_a[:m], step_a[:m], rtol=1e-12, atol=1e-14)


def test_scalar_point_form_equals_step_form() -> None:
    rng = np.random.default_rng(7)
    s = random_series(rng, 500)
    relax = SlipRelaxation(1)
    state = None
    for i in range(500):
        k, _ = relax.step(s["kappa"][i], s["alpha"][i], s["Vx"][i], s["dt"][i], s["sigma_kappa"][i], 0.3)
        state = s["kappa"][i] if state is None else relax_point(state, s["kappa"][i], s["Vx"][i],
                                                               s["dt"][i], s["sigma_kappa"][i])
        assert state == pytest.approx(k[0], rel=1e-14, abs=1e-16)


@settings(max_examples=100, deadline=None)
@given(n=st.integers(1, 2000), seed=st.integers(0, 2**31))
def test_linear_scan_matches_the_recurrence(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.random((2, n)) ** rng.uniform(0.01, 3)
    a[:, rng.random(n) < 0.02] = 0.0
    b = rng.normal(size=(2, n))
    x0 = rng.normal(size=2)
    expected = np.empty((2, n))
    x = x0.copy()
    for i in range(n):
        x = a[:, i] * x + b[:, i]
        expected[:, i] = x
    np.testing.assert_allclose(linear_scan(a, b, x0), expected, rtol=1e-11, atol=1e-12)


def test_sequence_has_no_nan_at_standstill_and_extremes() -> None:
    n = 1000
    k, a = relax_sequence(np.full(n, -1.0), np.full(n, 1.5), np.zeros(n), np.full(n, 1e9), 0.0, 0.3)
    assert np.all(np.isfinite(k)) and np.all(np.isfinite(a))
    np.testing.assert_array_equal(k, -1.0)
