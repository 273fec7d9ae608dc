"""The full steady-state evaluation, in MFeval 4.0's order (fullSteadyState).

`solve` works on numpy arrays as written (the batch path); `kernel.point` is the same function
compiled by numba for one operating point (the one-wheel hot path).
"""
from __future__ import annotations

from ._xp import NAN, all_, where
from .contact import contact_patch
from .forces import fx0, fy0, gxa, gyk, svyk
from .inputs import basic_quantities, default_pressure, limit_inputs, non_negative_load, zero_speed_alpha
from .moments import mx, my, mz, mz_coefficients
from .radius import effective_radius, loaded_radius_61, loaded_radius_62
from .relaxation import relaxation
from .turnslip import mz_zetas, no_spin, spin, zeta1, zeta2_zeta3


def solve(p, m, Fz, kappa, alpha, gamma, phit, Vx, P, omega_given, road_friction, radii=True, moments=True):
    """All MFeval outputs (OUTPUT_COLUMNS order) followed by the `limited` flag.

    radii=False skips the rolling and loaded radii (Re, omega, rho, Rl, Cz come back NaN), which no
    force or moment needs -- except omega in turn slip, which is then still solved.
    moments=False stops after the forces Fx, Fy (and mux, muy, Kxk, Kya): the moments, contact patch,
    loaded radius, relaxation and the `limited` flag (which turn slip's Mz can set) come back NaN /
    False. About half the cost of a full pass: a fitter's Fx and Fy stages need no more.
    """
    Fz = non_negative_load(Fz)
    uFz, ukappa, ualpha, ugamma, uVx = Fz, kappa, alpha, gamma, Vx
    P = default_pressure(p, P)
    if m.limits:
        Fz, Fz_low, kappa, kappa_low, alpha, gamma, phit, P, rs, limited = limit_inputs(
            p, Fz, kappa, alpha, gamma, phit, Vx, P)
        Fz_mz = where(Fz <= 0.0, 0.0, Fz_low)
    else:
        Fz_low, Fz_mz, kappa_low, rs, limited = Fz, Fz, kappa, 1.0, False
    b = basic_quantities(p, m.alpha_star, Fz, alpha, gamma, Vx, P, road_friction)
    dfz, dpi, alpha_star, gamma_star = b.dfz, b.dpi, b.alpha_star, b.gamma_star
    if radii or m.turn_slip:
        Re, Romega, omega = effective_radius(p, uVx, uFz, ukappa, dpi, omega_given)
    else:
        Re = Romega = omega = NAN * uFz

    if m.turn_slip:
        phi, eps_gamma = spin(p, Fz, alpha, gamma, phit, Vx, omega)
        z1 = zeta1(p, dfz, kappa, phi)
        z2, z3 = zeta2_zeta3(p, dfz, alpha, phi)
    else:
        phi = eps_gamma = 0.0  # unused without turn slip
        z1 = z2 = z3 = 1.0

    Fx0, mux, Kxk = fx0(p, m.limits, Fz, kappa, gamma, Vx, dfz, dpi, b.LMUX_star, z1, rs)
    lateral = fy0(p, m, Fz, b, gamma_star, Vx, z2, z3, rs, phi, eps_gamma)
    Fy0, muy, Kya = lateral.Fy0, lateral.muy, lateral.Kya
    G_yk = gyk(p, m.limits, kappa, alpha_star, gamma_star, dfz)
    G_xa = gxa(p, m.limits, kappa, alpha_star, gamma_star, dfz)
    Fx = G_xa * Fx0  # (4.E50)
    SVyk = svyk(p, Fz, kappa, alpha_star, gamma_star, dfz, muy, z2, rs)
    Fy = G_yk * Fy0 + SVyk  # (4.E58)
    if not moments:
        nan = NAN * uFz
        if not radii:
            Re = omega = nan
        return (Fx, Fy, uFz, nan, nan, nan, kappa_low, zero_speed_alpha(ualpha, uVx), ugamma, phit, uVx, P, Re,
                nan, nan, nan, mux, abs(muy) if m.limits else muy, omega, nan, nan, nan, nan, nan, nan, Kya, nan,
                nan, Kxk, False)

    if m.turn_slip:
        zetas = mz_zetas(p, Fz_mz, dfz, gamma, phit, phi, muy, G_yk, eps_gamma, z2)
        limited = limited | (zetas.zeta7_imag > 0.0)  # MFeval's complex zeta7 (turnslip.py docstring)
    else:
        zetas = no_spin()
    coefficients = mz_coefficients(p, m.limits, Fz_mz, gamma, Vx, b, lateral, zetas)
    # Mz' uses the pure lateral force at zero camber (and, for MF 5.2, SVyk with that friction)
    if all_(gamma_star == 0.0):
        Fy0_g0, muy_g0 = Fy0, muy  # fy0 depends on camber only through gamma*
    else:
        lateral_g0 = fy0(p, m, Fz, b, 0.0, Vx, z2, z3, rs, phi, eps_gamma)
        Fy0_g0, muy_g0 = lateral_g0.Fy0, lateral_g0.muy
    if p.is_mf52:
        SVyk_g0 = svyk(p, Fz, kappa, alpha_star, gamma_star, dfz, muy_g0, 1.0, rs)
    else:
        SVyk_g0 = 0.0
    Mz, t, Mzr = mz(p, kappa, gamma, Fx, Fy, Kxk, G_yk, Fy0_g0, SVyk_g0, b, coefficients, rs)
    Mx = mx(p, Fz, gamma, dpi, Fy)
    My = my(p, uFz, ukappa, gamma, uVx, P, Fx)

    if not radii:
        Re = omega = rho = Rl = Cz = NAN * uFz
    elif p.is_mf61:
        rho, Rl, Cz = loaded_radius_61(p, Fz_low, Fx, Fy, dpi, omega, Romega)
    else:
        rho, Rl, Cz = loaded_radius_62(p, Fz, gamma, Fx, Fy, dpi, omega, Romega)
    a, b = contact_patch(p, uFz, dpi)
    Cx, Cy_carcass, sigma_x, sigma_y = relaxation(p, Fz, gamma, P, Kxk, Kya)
    if m.limits:
        muy = abs(muy)  # MFeval reports a positive friction coefficient
    alpha_out = zero_speed_alpha(ualpha, uVx)
    return (Fx, Fy, uFz, Mx, My, Mz, kappa_low, alpha_out, ugamma, phit, uVx, P, Re,
            rho, 2.0 * a, t, mux, muy, omega, Rl, 2.0 * b, Mzr, Cx, Cy_carcass, Cz, Kya, sigma_x,
            sigma_y, Kxk, limited)
