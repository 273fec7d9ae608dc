"""Relaxation-length slip dynamics: exact step response, steady state, standstill, and the
sequence (scan) form against stepping."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tyre_node.physics.transient import decay, decay_point, linear_scan, ramp_share_point, relax_point, relax_sequence


class Wheel:
    """One wheel's relaxed slips stepped sample by sample with `relax_point`, as `physics.wheel.step`
    (the node) and the simulator's plant do: a fresh or restarted wheel starts in the steady state
    of its first input, and the slip angle relaxes as its tangent."""

    def __init__(self) -> None:
        self.kappa: float | None = None
        self.tan_alpha = 0.0

    def step(self, kappa: float, alpha: float, Vx: float, dt: float, sigma_kappa: float,
             sigma_alpha: float) -> tuple[float, float]:
        if self.kappa is None:
            self.kappa, self.tan_alpha = kappa, math.tan(alpha)
        else:
            self.kappa = relax_point(self.kappa, kappa, Vx, dt, sigma_kappa)
            self.tan_alpha = relax_point(self.tan_alpha, math.tan(alpha), Vx, dt, sigma_alpha)
        return self.kappa, math.atan(self.tan_alpha)


def test_step_response_has_time_constant_sigma_over_speed() -> None:
    sigma, vx, dt = 0.4, 20.0, 1e-3          # tau = 20 ms
    wheel = Wheel()
    wheel.step(0.0, 0.0, vx, dt, sigma, sigma)          # start steady at zero slip
    kappa_step, alpha_step = 0.05, math.radians(4.0)
    t = np.arange(1, 101) * dt
    out_k, out_a = np.array([wheel.step(kappa_step, alpha_step, vx, dt, sigma, sigma) for _ in t]).T
    expected = 1.0 - np.exp(-t * vx / sigma)                # closed-form first-order response
    np.testing.assert_allclose(out_k, kappa_step * expected, rtol=1e-12)
    np.testing.assert_allclose(np.tan(out_a), math.tan(alpha_step) * expected, rtol=1e-12)
    # one time constant in: 63.2 % of the step
    tau_index = int(round(sigma / vx / dt)) - 1
    assert out_k[tau_index] / kappa_step == pytest.approx(1 - math.exp(-1), rel=1e-12)
    # the sequence form gives the same response
    seq_k, seq_a = relax_sequence(np.r_[0.0, np.full(t.size, kappa_step)], np.r_[0.0, np.full(t.size, alpha_step)],
                                  vx, dt, sigma, sigma)
    np.testing.assert_allclose(seq_k[1:], out_k, rtol=1e-12)
    np.testing.assert_allclose(seq_a[1:], out_a, rtol=1e-12)


def test_any_step_size_is_exact_and_stable() -> None:
    """One big step equals many small ones (exact discretisation), even for dt >> tau."""
    for dt_total in (1e-4, 0.02, 5.0):
        coarse = relax_point(0.0, 0.1, 15.0, dt_total, 0.3)
        fine = 0.0
        for _ in range(1000):
            fine = relax_point(fine, 0.1, 15.0, dt_total / 1000, 0.3)
        assert coarse == pytest.approx(fine, rel=1e-11, abs=1e-15)
        assert 0.0 <= coarse <= 0.1


def test_steady_state_equals_input() -> None:
    for target_k, target_a in zip([0.1, -0.3, 0.0], np.radians([5.0, -12.0, 80.0]), strict=True):
        k, a = relax_sequence(np.r_[0.0, np.full(200, target_k)], np.r_[0.0, np.full(200, target_a)],
                              10.0, 0.01, 0.3, 0.3)
        assert k[-1] == pytest.approx(target_k, rel=1e-13, abs=1e-15)
        assert a[-1] == pytest.approx(target_a, rel=1e-13)


def test_first_sample_starts_steady_and_restart_restarts() -> None:
    kappa, alpha = [0.2, 0.0, 0.5, 0.0], [0.1, 0.0, 0.0, 0.0]
    k, a = relax_sequence(kappa, alpha, 10.0, 0.01, 0.3, 0.3, restart=[False, False, True, False])
    assert k[0] == 0.2 and a[0] == pytest.approx(0.1, rel=1e-15)
    assert 0.0 < k[1] < 0.2
    assert k[2] == 0.5 and 0.0 < k[3] < 0.5


def test_standstill_freezes_state_without_nan() -> None:
    for dt in (0.0, 0.01, 1e6):
        for vx in (0.0, -0.0):
            assert relax_point(0.1, 0.9, vx, dt, 0.3) == 0.1
    # zero relaxation length: no lag, even at standstill (no 0/0)
    assert relax_point(0.1, 0.9, 0.0, 0.01, 0.0) == 0.9


def test_reverse_speed_relaxes_with_abs_vx() -> None:
    assert relax_point(0.0, 0.1, 12.0, 0.01, 0.3) == relax_point(0.0, 0.1, -12.0, 0.01, 0.3)


def test_negative_dt_is_refused() -> None:
    for dt in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="time steps"):
            relax_sequence([0.0, 0.1], [0.0, 0.0], 10.0, [0.0, dt], 0.3, 0.3)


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
    wheel = Wheel()
    step_k, step_a = np.empty(n), np.empty(n)
    for i in range(n):
        if restart[i]:
            wheel = Wheel()
        step_k[i], step_a[i] = wheel.step(s["kappa"][i], s["alpha"][i], s["Vx"][i], s["dt"][i],
                                          s["sigma_kappa"][i], s["sigma_alpha"][i])
        if n > 5000 and i > 3000:
            break
    m = i + 1
    # same equations; the scan only reorders the multiplications: agreement to rounding
    np.testing.assert_allclose(seq_k[:m], step_k[:m], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(seq_a[:m], step_a[:m], rtol=1e-12, atol=1e-14)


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


def test_first_order_hold_is_exact_for_a_ramp_and_equals_the_step_form() -> None:
    """A ramp input u = r t is piecewise linear, so the first-order hold is exact at any step size:
    x(t) = r t - r (sigma/|Vx|) (1 - exp(-|Vx| t / sigma)) from x(0) = u(0) = 0 (the zero-order hold lags
    the ramp by about half a step more). The sequence form equals stepping relax_point with
    previous_target; sigma 0 is no lag, Vx 0 freezes, and the state stays between its inputs."""
    rng = np.random.default_rng(3)
    vx, sigma, rate = 12.0, 0.3, 0.8
    dt = rng.uniform(0.001, 0.05, 200)
    dt[0] = 0.0
    t = np.cumsum(dt)
    u = rate * t
    exact = rate * t - rate * sigma / vx * -np.expm1(-vx * t / sigma)
    foh, _ = relax_sequence(u, np.zeros_like(u), vx, dt, sigma, 0.4, first_order_hold=True)
    zoh, _ = relax_sequence(u, np.zeros_like(u), vx, dt, sigma, 0.4)
    np.testing.assert_allclose(foh, exact, rtol=1e-12, atol=1e-15)
    assert np.abs(zoh - exact).max() > 1e-3
    stepped = [u[0]]
    for i in range(1, len(u)):
        stepped.append(relax_point(stepped[-1], u[i], vx, dt[i], sigma, previous_target=u[i - 1]))
    np.testing.assert_allclose(foh, stepped, rtol=1e-12, atol=1e-15)
    assert relax_point(0.3, 1.0, vx, 0.01, 0.0, previous_target=0.0) == 1.0
    assert relax_point(0.3, 1.0, 0.0, 0.01, sigma, previous_target=0.0) == 0.3
    for h in (1e-9, 1e-5, 1e-3, 0.1, 1.0, 30.0):  # c in [0, 1 - E]: a convex combination, no overshoot
        e, r = decay_point(1.0, h, 1.0)
        c = ramp_share_point(1.0, h, 1.0, e, r)
        assert 0.0 <= c <= r
        # reference: the closed form where it does not cancel, its Taylor series h/2 - h^2/3 + h^3/8 - h^4/30 below
        reference = r / h - e if h >= 0.01 else h / 2 - h**2 / 3 + h**3 / 8 - h**4 / 30
        assert c == pytest.approx(reference, rel=1e-9)
