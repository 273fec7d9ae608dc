"""First-order relaxation-length slip dynamics (transient slip), per wheel.

    sigma_kappa * dkappa'/dt + |Vx| * kappa' = |Vx| * kappa
    sigma_alpha * dtheta'/dt + |Vx| * theta' = |Vx| * tan(alpha)       (alpha' = atan(theta'))

(the single-point relaxation-length model of Pacejka, TVD 3rd ed., used by MF-Tyre for transient
slip; the relaxation lengths come from the .tir, MF 6.1 sigma = K / C, or are given explicitly.)

Discretisation. Over a step of length dt the inputs (kappa, tan alpha, Vx, sigma) are held at
the values of the sample that ends the step (zero-order hold on the newest sample), and the
linear ODE is solved exactly:

    x_n = E_n x_{n-1} + (1 - E_n) u_n,      E_n = exp(-|Vx_n| dt_n / sigma_n)

so it is stable for any dt (0 <= E <= 1), exact for piecewise-constant inputs, gives the
time constant sigma / |Vx| of a step response at every sample, and freezes the state at
Vx = 0 (E = 1: no rolling, no relaxation). sigma = 0 means no lag (E = 0: x_n = u_n).

The slip-angle state is the relaxed tangent theta' (the equation relaxes towards tan alpha);
it is returned as an angle, atan(theta'), so that the steady state equals the input angle.

First-order hold (optional, ``previous_target`` / ``first_order_hold``): the input moves linearly from
the previous sample's u_{n-1} to u_n over the step, and the ODE is again solved exactly:

    x_n = E_n x_{n-1} + (1 - E_n) u_n - c_n (u_n - u_{n-1}),   c_n = (1 - E_n) / h_n - E_n,  h_n = |Vx_n| dt_n / sigma_n

(x_n is a convex combination of x_{n-1}, u_{n-1} and u_n: 0 <= c_n <= 1 - E_n; c = 0 at h = 0 and for
sigma = 0). Why: the simulator's plant integrates between the published samples (500-1000 Hz against
100 Hz), so its inputs move between them; holding the newest sample over the step makes the relaxed slip
lead the plant's by about half a sample, and at a lock or a release (tens of ms) that is most of the
lag. Measured on the medium suite's test bags (docs/FUSION.md, 2026-12-18, with the non-linear lengths):
the Fx excess of the plant's own tyre at the node's kappa' fell on 15 of 16 fold groups.

A fresh or reset wheel starts in the steady state of its first input (x = u): a node started
mid-run does not invent a transient from zero slip.

Two forms, one set of equations (:func:`decay`, :func:`_relax`):
- :func:`relax_point` — one state, python floats (the node's and the simulator's per-wheel path);
- :func:`relax_sequence` — one wheel's whole time series (the trainer), as an exact linear
  scan (blocked Hillis-Steele prefix scan of the affine maps x -> E x + (1 - E) u): O(N log B)
  numpy work, no python loop per sample. It equals stepping to rounding (~1e-15 relative), not
  bit for bit: the scan multiplies in a different order.

The relaxation lengths themselves, beyond the constant MF 6.1 sigma = K / C (used by the
simulator's plant, `sim/plant.py`, and as an option by the node's wheel evaluator, `physics/wheel.py`
``relaxation="nonlinear"``):

- **non-linear relaxation length** (Pacejka, TVD 3rd ed., ch. 7-8, the chord form): the carcass
  deflection sigma * slip' must equal F / C, so sigma = |F| / (C |slip'|) = sigma0 |F(slip')| / (|K| |slip'|):
  sigma0 in the linear range, shrinking in sliding, where the deflection saturates at mu Fz / C
  (:func:`chord_share`, floored at CHORD_SHARE_FLOOR so the length never reaches 0).
  **Centred chord** for sigma_kappa: the chord runs from the force at zero slip, sigma0 |Fx(kappa') - Fx(0)| /
  (|K| |kappa'|), Fx(0) at the same slip angle, load and camber. A real tyre has a zero-slip Fx (rolling
  resistance, PHX1/PVX1 shifts: 24-220 N at 2-6 kN on the PAC2002, MF 6.1 and VW files in `config/tyres`), so Fx crosses
  zero beside kappa' = 0, and the chord from the origin fell to the floor there: the relaxed slip jumped to
  the input in one step. In the simulator that fed the wheel's spin and held lightly loaded tyres in a
  sample-to-sample slip limit cycle (max |kappa| 0.069 and 0.137 in a wet slalom at 500 Hz, 0.006 and
  0.004 centred; `test/test_sim_release.py`). sigma_alpha keeps the chord from the origin: Fy feeds no wheel
  state that could cycle, and centring it on Fy(alpha = 0) (camber thrust, ply steer) moved the plant's Fy in
  lateral manoeuvres by under 1 N RMS (wet slalom, 500 against 4000 Hz: 1.6 -> 0.9 N), while it would change
  the node's own tyre's Fy under camber, and with it the shipped checkpoint's inputs;
- **low-speed fade** of sigma_kappa (this package's low-speed slip model, after MF-Tyre's treatment of
  transient slip near standstill, TVD 3rd ed. ch. 8: the slip becomes steady-state there): the share
  (1 - cos(pi (2|Vx|/V_fade - 1))) / 2 between V_fade/2 and V_fade, 0
  below V_fade/2 (steady-state slip near standstill), 1 above (:func:`low_speed_share`). Why: the
  relaxation time sigma/|Vx| grows without bound as the car slows, while the wheel's spin time does
  not (the ringing of issue 16, `test/test_sim_release.py`).
Each has a float form (the per-state paths) and an array form (the trainer); tests hold them equal.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

ArrayLike = Any

_SCAN_BLOCK = 256


def decay(Vx: ArrayLike, dt: ArrayLike, sigma: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """(E, 1 - E) with E = exp(-|Vx| dt / sigma); sigma <= 0 means no lag (E = 0)."""
    Vx, dt, sigma = (np.asarray(v, dtype=float) for v in (Vx, dt, sigma))
    lagged = sigma > 0.0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        h = np.where(lagged, np.abs(Vx) * dt / np.where(lagged, sigma, 1.0), np.inf)
    return np.exp(-h), -np.expm1(-h)


def decay_point(Vx: float, dt: float, sigma: float) -> tuple[float, float]:
    """Scalar :func:`decay` for python floats."""
    if sigma <= 0.0:
        return 0.0, 1.0
    h = abs(Vx) * dt / sigma
    return math.exp(-h), -math.expm1(-h)


def _relax(state: ArrayLike, target: ArrayLike, e: ArrayLike, one_minus_e: ArrayLike) -> ArrayLike:
    """Exact solution over one step of the first-order lag, input held at target."""
    return e * state + one_minus_e * target


_RAMP_SERIES_H = 1e-4   # below this h, c = h/2 - h^2/3 + h^3/8 (the closed form cancels to rounding there)


def ramp_share_point(Vx: float, dt: float, sigma: float, e: float, one_minus_e: float) -> float:
    """c = (1 - E)/h - E of the first-order hold (module docstring); 0 for sigma <= 0 or h = 0."""
    if sigma <= 0.0:
        return 0.0
    h = abs(Vx) * dt / sigma
    if h < _RAMP_SERIES_H:
        return h * (0.5 - h * (1.0 / 3.0 - h / 8.0))
    return one_minus_e / h - e


def ramp_share(Vx: ArrayLike, dt: ArrayLike, sigma: ArrayLike, e: np.ndarray, one_minus_e: np.ndarray) -> np.ndarray:
    """:func:`ramp_share_point` on arrays."""
    Vx, dt, sigma = (np.asarray(v, dtype=float) for v in (Vx, dt, sigma))
    lagged = sigma > 0.0
    h = np.where(lagged, np.abs(Vx) * dt / np.where(lagged, sigma, 1.0), 0.0)
    small = h < _RAMP_SERIES_H
    series = h * (0.5 - h * (1.0 / 3.0 - h / 8.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        closed = one_minus_e / np.where(small, 1.0, h) - e
    return np.where(lagged, np.where(small, series, closed), 0.0)


def relax_point(state: float, target: float, Vx: float, dt: float, sigma: float,
                previous_target: float | None = None) -> float:
    """One relaxation step for one scalar state (python floats); with `previous_target` the input
    moves linearly from it to `target` over the step (first-order hold, module docstring)."""
    e, one_minus_e = decay_point(Vx, dt, sigma)
    x = _relax(state, target, e, one_minus_e)
    if previous_target is not None:
        x -= ramp_share_point(Vx, dt, sigma, e, one_minus_e) * (target - previous_target)
    return x


def _check_dt(dt: ArrayLike) -> None:
    if np.any(~(np.asarray(dt, dtype=float) >= 0.0)):
        raise ValueError(f"time steps must be finite and >= 0, got {dt!r}")


def linear_scan(a: np.ndarray, b: np.ndarray, x0: ArrayLike = 0.0) -> np.ndarray:
    """x_n = a_n x_{n-1} + b_n along the last axis (x_{-1} = x0), exactly, without a python loop.

    Blocked Hillis-Steele prefix scan of the affine maps: within blocks of _SCAN_BLOCK samples
    log2(block) vectorised passes compose the maps; the block-to-block carry is the same scan,
    applied recursively to the blocks' composed maps. Needs 0 <= a <= 1 for its error bound
    (products never overflow; they may underflow to 0, which is exact enough).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    lead, n = a.shape[:-1], a.shape[-1]
    if n == 0:
        return np.empty_like(b)
    x0 = np.broadcast_to(np.asarray(x0, dtype=float), lead)
    block = min(_SCAN_BLOCK, n)
    n_blocks = -(-n // block)
    pad = n_blocks * block - n
    # padding with the identity map (a = 1, b = 0) leaves the scan unchanged
    A = np.concatenate([a, np.ones(lead + (pad,))], axis=-1).reshape(lead + (n_blocks, block))
    B = np.concatenate([b, np.zeros(lead + (pad,))], axis=-1).reshape(lead + (n_blocks, block))
    step = 1
    while step < block:
        B[..., step:] += A[..., step:] * B[..., :-step]
        A[..., step:] *= A[..., :-step]
        step *= 2
    if n_blocks == 1:
        entry = x0[..., None]
    else:
        ends = linear_scan(A[..., :-1, -1], B[..., :-1, -1], x0)
        entry = np.concatenate([x0[..., None], ends], axis=-1)
    x = A * entry[..., None] + B
    return x.reshape(lead + (n_blocks * block,))[..., :n]


def relax_sequence(kappa: ArrayLike, alpha: ArrayLike, Vx: ArrayLike, dt: ArrayLike,
                   sigma_kappa: ArrayLike, sigma_alpha: ArrayLike,
                   restart: ArrayLike | None = None, first_order_hold: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Relax one wheel's whole time series; equals :func:`relax_point` stepped sample by sample (with
    `first_order_hold`, stepped with previous_target = the previous sample's input).

    kappa, alpha, Vx, sigma_*: per sample (or scalars); dt[i]: time from sample i-1 to sample i
    (dt[0] is ignored: the first sample starts steady). restart: optional boolean per sample,
    True where the state restarts steady at that sample (as a fresh wheel does).
    Returns (kappa', alpha') per sample.
    """
    kappa = np.atleast_1d(np.asarray(kappa, dtype=float))
    n = np.broadcast_shapes(kappa.shape, np.shape(alpha), np.shape(Vx), np.shape(dt),
                            np.shape(sigma_kappa), np.shape(sigma_alpha))
    if len(n) != 1:
        raise ValueError(f"relax_sequence takes one wheel's 1-D series, got shape {n}")
    kappa = np.broadcast_to(kappa, n)
    tan_alpha = np.tan(np.broadcast_to(np.asarray(alpha, dtype=float), n))
    dt = np.broadcast_to(np.asarray(dt, dtype=float), n).copy()
    dt[0] = 0.0
    _check_dt(dt)
    restart_mask = (np.zeros(n, dtype=bool) if restart is None
                    else np.broadcast_to(np.asarray(restart, dtype=bool), n).copy())
    restart_mask[0] = True
    e_k, r_k = decay(Vx, dt, sigma_kappa)
    e_a, r_a = decay(Vx, dt, sigma_alpha)
    e = np.stack([np.broadcast_to(e_k, n), np.broadcast_to(e_a, n)])
    r = np.stack([np.broadcast_to(r_k, n), np.broadcast_to(r_a, n)])
    targets = np.stack([kappa, tan_alpha])
    # b_n = (1 - E_n) u_n: the same product the step form computes
    b = r * targets
    if first_order_hold:
        c = np.stack([np.broadcast_to(ramp_share(Vx, dt, sigma_kappa, e_k, r_k), n),
                      np.broadcast_to(ramp_share(Vx, dt, sigma_alpha, e_a, r_a), n)])
        b = b - c * (targets - np.concatenate([targets[:, :1], targets[:, :-1]], axis=1))
    e[:, restart_mask] = 0.0
    b[:, restart_mask] = targets[:, restart_mask]
    relaxed = linear_scan(e, b)
    return relaxed[0], np.arctan(relaxed[1])


# ------------------------------------------------------------------ relaxation lengths (module docstring)
RELAXATIONS = ("linear", "nonlinear")  # the relaxation lengths' models: sigma0, or chord share and fade
CHORD_SHARE_FLOOR = 0.05      # the non-linear relaxation length never falls below 5 % of sigma0
DEFAULT_FADE_SPEED = 5.0      # m/s, V_fade: sigma_kappa fades to 0 below it (the plant's and the node's default)
ZERO_SLIP_OUTPUTS = ("Fx",)   # what the centred chord needs of the MF at kappa = 0 (one tuple object: cheapest)
_CHORD_SLIP_EPS = 1e-9        # |K slip| below this (N) is the linear range: share 1


def chord_share_point(force: float, stiffness: float, slip: float, force_at_zero_slip: float = 0.0) -> float:
    """|F - F(0)| / (|K| |slip|) clipped to [CHORD_SHARE_FLOOR, 1]: sigma / sigma0 of the non-linear relaxation
    length (chord stiffness over slip stiffness); 1 in the linear range. The chord runs from the force at
    zero slip (module docstring, "centred chord"): from the origin instead, a tyre with a zero-slip force
    would see sigma collapse to the floor where F crosses zero beside slip 0."""
    denom = abs(stiffness * slip)
    if denom < _CHORD_SLIP_EPS:
        return 1.0
    return min(max(abs(force - force_at_zero_slip) / denom, CHORD_SHARE_FLOOR), 1.0)


def chord_share(force: ArrayLike, stiffness: ArrayLike, slip: ArrayLike,
                force_at_zero_slip: ArrayLike = 0.0) -> np.ndarray:
    """:func:`chord_share_point` on arrays."""
    denom = np.abs(np.asarray(stiffness, dtype=float) * np.asarray(slip, dtype=float))
    linear = denom < _CHORD_SLIP_EPS
    chord = np.asarray(force, dtype=float) - np.asarray(force_at_zero_slip, dtype=float)
    share = np.abs(chord) / np.where(linear, 1.0, denom)
    return np.where(linear, 1.0, np.clip(share, CHORD_SHARE_FLOOR, 1.0))


def low_speed_share_point(vx: float, fade_speed: float) -> float:
    """The share of sigma_kappa kept at speed vx: 1 at |vx| >= fade_speed, 0 at |vx| <= fade_speed / 2,
    a cosine ramp between (the low-speed fade of the module docstring)."""
    speed = abs(vx)
    if speed >= fade_speed:
        return 1.0
    if speed <= 0.5 * fade_speed:
        return 0.0
    return 0.5 * (1.0 - math.cos(math.pi * (2.0 * speed / fade_speed - 1.0)))


def low_speed_share(vx: ArrayLike, fade_speed: float) -> np.ndarray:
    """:func:`low_speed_share_point` on arrays."""
    speed = np.abs(np.asarray(vx, dtype=float))
    ramp = 0.5 * (1.0 - np.cos(np.pi * (2.0 * speed / fade_speed - 1.0)))
    return np.where(speed >= fade_speed, 1.0, np.where(speed <= 0.5 * fade_speed, 0.0, ramp))
