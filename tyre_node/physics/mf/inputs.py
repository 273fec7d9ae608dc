"""Input handling before the Magic Formula proper (MFeval ``parseInputs`` and ``calculateBasic``).

Limit checks (useMode hundreds digit 1) clip the inputs to the .tir ranges and apply MFeval's
low-speed model below VXLOW: a linear reduction of kappa, alpha and phit, and a smooth
(1 - cos) reduction factor for the shifts, Mzr and t used later.
"""
from __future__ import annotations

from collections import namedtuple

from ._xp import EPS, PI, any_, cos, maximum, minimum, sign, sin, sqrt, tan, where

# MFeval's epsilon (4.E6a), taken with the sign of the quantity it protects.
EPSILON = 1e-6

Basic = namedtuple("Basic", "dfz dpi alpha_star gamma_star cos_alpha_prime LMUX_star LMUY_star")
"""The normalised load and pressure, the starred slips and the friction scalings (calculateBasic)."""


def non_negative_load(Fz):
    """A negative load is no load (MFeval parseInputs)."""
    return where(Fz < 0.0, 0.0, Fz)


def default_pressure(p, P):
    """P = 0 means "not given": use INFLPRES, as MFeval does for an all-zero pressure column."""
    return where(P == 0.0, p.INFLPRES, P)


def limit_inputs(p, Fz, kappa, alpha, gamma, phit, Vx, P):
    """Clip inputs to the .tir ranges and apply the low-speed reductions (limit checks on).

    Returns (Fz, Fz_lowLimit, kappa, kappa_low, alpha, gamma, phit, P, reduction_smooth, limited).
    `kappa_low` is the low-speed-reduced but unclipped kappa MFeval reports.
    """
    if any_(phit != 0.0):
        phit = phit * cos(alpha)  # MFeval: turn slip weighted by cos(alpha), "empirically discovered"
    is_low_speed = abs(Vx) <= p.VXLOW
    if any_(is_low_speed):
        reduction_linear = where(is_low_speed, abs(Vx * p.inv_VXLOW), 1.0)
        w_vlow = 0.5 * (1.0 + cos(PI * (Vx * p.inv_VXLOW)))
        reduction_smooth = where(is_low_speed, 1.0 - w_vlow, 1.0)
        kappa = kappa * reduction_linear
        phit = phit * reduction_linear
    else:
        reduction_smooth = 1.0  # a float or an array
    kappa_low = kappa
    phit = where(Vx < 0.0, -phit, phit)  # turn slip changes sign when running backwards
    speed_sum = abs(Vx) + abs(tan(alpha) * Vx)
    is_low_speed_alpha = speed_sum < p.VXLOW
    if any_(is_low_speed_alpha):
        alpha = alpha * where(is_low_speed_alpha, speed_sum * p.inv_VXLOW, 1.0)
    limited = ((alpha < p.ALPMIN) | (alpha > p.ALPMAX) | (gamma < p.CAMMIN) | (gamma > p.CAMMAX)
               | (Fz > p.FZMAX) | (Fz < p.FZMIN) | (P < p.PRESMIN) | (P > p.PRESMAX)
               | (kappa < p.KPUMIN) | (kappa > p.KPUMAX))
    alpha = minimum(maximum(alpha, p.ALPMIN), p.ALPMAX)
    gamma = minimum(maximum(gamma, p.CAMMIN), p.CAMMAX)
    Fz = minimum(Fz, p.FZMAX)
    Fz_lowLimit = maximum(Fz, p.FZMIN)  # only some moment equations use this one
    P = minimum(maximum(P, p.PRESMIN), p.PRESMAX)
    kappa = minimum(maximum(kappa, p.KPUMIN), p.KPUMAX)
    return Fz, Fz_lowLimit, kappa, kappa_low, alpha, gamma, phit, P, reduction_smooth, limited


def basic_quantities(p, alpha_star_mode, Fz, alpha, gamma, Vx, P, road_friction):
    """A `Basic`: dfz, dpi, alpha*, gamma*, cos(alpha') and the friction scaling factors (calculateBasic).

    `road_friction` multiplies LMUX and LMUY: the MF-Tyre way to model a road's friction level.
    """
    Vsy = tan(alpha) * abs(Vx)  # (2.12), ISO sign convention
    Vc = sqrt(Vx * Vx + Vsy * Vsy)  # contact centre speed, Vcy = Vsy
    dfz = (Fz - p.Fz0_prime) / p.Fz0_prime  # (4.E2a)
    dpi = (P - p.NOMPRES) / p.NOMPRES  # (4.E2b)
    if alpha_star_mode:
        alpha_star = tan(alpha) * sign(Vx)  # (4.E3)
        gamma_star = sin(gamma)  # (4.E4)
    else:
        alpha_star = alpha
        gamma_star = gamma
    Vc_prime = Vc + EPSILON  # (4.E6a); Vc >= 0 so sign(Vc) = 1
    cos_alpha_prime = Vx / Vc_prime  # cos of alpha' = acos(Vx / Vc') (4.E6)
    # (4.E7) with LMUV = 0 and (4.E8) with A_mu = 1 (MFeval: matches TNO): lambda* = lambda' = lambda
    LMUX_star = p.LMUX * road_friction
    LMUY_star = p.LMUY * road_friction
    return Basic(dfz, dpi, alpha_star, gamma_star, cos_alpha_prime, LMUX_star, LMUY_star)


def zero_speed_alpha(alpha, Vx):
    """MFeval reports alpha = 0 at exactly zero speed."""
    return where(Vx == 0.0, 0.0, alpha)


def add_eps(omega):
    """MFeval adds eps to a given omega (to keep the free radius away from 0/0)."""
    return omega + EPS
