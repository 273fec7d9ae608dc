"""Moments: aligning moment Mz (4.E31-4.E49, 4.E71-4.E78), overturning Mx, rolling resistance My.

MFeval 4.0's choices, which match TNO's solver: Bt per Besselink et al. (2010) A58 and Dt per A60
(gamma, not |gamma*|); A54/A55 for the equivalent slips and A56 for s (FNOMIN, not Fz0');
t multiplied by LFZO; Mx per eq. (49) of Besselink's draft paper (QSX12..QSX14); My per A48;
MF 5.2 branches from the MF-Tyre equation manual.
"""
from __future__ import annotations

from collections import namedtuple

from ._xp import INF, PI, any_, atan, cos, cosh, minimum, sign, sign1, sin, sqrt, tan, where

MzCoefficients = namedtuple("MzCoefficients", "alpha_r alpha_t Kya_prime Bt Ct Dt Et Br Cr Ci Dr")
"""The trail (B/C/D/Et at alpha_t) and residual moment (B/C/Dr at alpha_r) factors; Cr + i*Ci."""


def mz_coefficients(p, limits, Fz_mz, gamma, Vx, b, lateral, z):
    """Trail and residual moment factors, `MzCoefficients` (MFeval calculateMz0).

    Fz_mz: the low-limited load; b: `inputs.Basic`; lateral: `forces.Lateral` (Kya, By, Cy, SHy, SVy);
    z: `turnslip.MzZetas`. Cr + i*Ci is MFeval's (complex, in turn slip) Cr = zeta7 (turnslip.py).
    """
    dfz, dpi, alpha_star, gamma_star, LMUY_star = b.dfz, b.dpi, b.alpha_star, b.gamma_star, b.LMUY_star
    Kya = lateral.Kya
    R0 = p.UNLOADED_RADIUS
    SHt = p.QHZ1 + p.QHZ2 * dfz + (p.QHZ3 + p.QHZ4 * dfz) * gamma_star  # (4.E35)
    Kya_prime = Kya + p.EPSILON_K * sign1(Kya)  # (4.E39)
    SHf = lateral.SHy + lateral.SVy / Kya_prime  # (4.E38)
    alpha_r = alpha_star + SHf  # (4.E37)
    alpha_t = alpha_star + SHt  # (4.E34)
    Dt = ((p.QDZ1 + p.QDZ2 * dfz) * (1.0 - p.PPZ1 * dpi) * (1.0 + p.QDZ3 * gamma + p.QDZ4 * gamma * gamma)
          * Fz_mz * (R0 / p.Fz0_prime) * p.LTR * z.zeta5)  # (A60)
    Bt = ((p.QBZ1 + p.QBZ2 * dfz + p.QBZ3 * dfz * dfz) * (1.0 + p.QBZ4 * gamma + p.QBZ5 * abs(gamma))
          * p.LKY / LMUY_star)  # (A58)
    Ct = p.QCZ1  # (4.E41)
    Et = ((p.QEZ1 + p.QEZ2 * dfz + p.QEZ3 * dfz * dfz)
          * (1.0 + (p.QEZ4 + p.QEZ5 * gamma_star) * (2.0 / PI) * atan(Bt * Ct * alpha_t)))  # (4.E44)
    if limits:
        Et = minimum(Et, 1.0)
    Dr = (Fz_mz * R0 * ((p.QDZ6 + p.QDZ7 * dfz) * p.LRES * z.zeta2
                        + ((p.QDZ8 + p.QDZ9 * dfz) * (1.0 + p.PPZ2 * dpi)
                           + (p.QDZ10 + p.QDZ11 * dfz) * abs(gamma_star)) * gamma_star * p.LKZC * z.zeta0)
          * LMUY_star * sign(Vx) * cos(alpha_star) + z.zeta8 - 1.0)  # (4.E47)
    Br = (p.QBZ9 * p.LKY / LMUY_star + p.QBZ10 * lateral.By * lateral.Cy) * z.zeta6  # (4.E45)
    Cr = z.zeta7  # (4.E46)
    Ci = z.zeta7_imag
    return MzCoefficients(alpha_r, alpha_t, Kya_prime, Bt, Ct, Dt, Et, Br, Cr, Ci, Dr)


def mz(p, kappa, gamma, Fx, Fy, Kxk, Gyk, Fy0_g0, SVyk_g0, b, c, reduction_smooth):
    """Combined slip aligning moment. Returns (Mz, t, Mzr).

    Fy0_g0 / SVyk_g0: pure Fy and SVyk at gamma = 0; b: `inputs.Basic`; c: `MzCoefficients`.
    """
    dfz = b.dfz
    Bt, Ct, Dt, Et, Br, Cr, Ci, Dr = c.Bt, c.Ct, c.Dt, c.Et, c.Br, c.Cr, c.Ci, c.Dr
    R0 = p.UNLOADED_RADIUS
    k_ratio2 = (Kxk / c.Kya_prime) ** 2 * kappa * kappa
    alpha_r_eq = atan(sqrt(tan(c.alpha_r) ** 2 + k_ratio2)) * sign(c.alpha_r)  # (A54)
    alpha_t_eq = atan(sqrt(tan(c.alpha_t) ** 2 + k_ratio2)) * sign(c.alpha_t)  # (A55)
    s = R0 * (p.SSZ1 + p.SSZ2 * (Fy / p.FNOMIN) + (p.SSZ3 + p.SSZ4 * dfz) * gamma) * p.LS  # (A56)
    Br_alpha = atan(Br * alpha_r_eq)
    # (4.E75) with complex Cr + i*Ci in turn slip: real(Dr*cos((Cr + i*Ci)*x)), as MFeval (turnslip.py)
    Mzr = Dr * cos(Cr * Br_alpha) * cosh(Ci * Br_alpha)
    Fy_prime = Gyk * Fy0_g0  # (4.E74)
    Ba = Bt * alpha_t_eq
    t = Dt * cos(Ct * atan(Ba - Et * (Ba - atan(Ba)))) * b.cos_alpha_prime  # (4.E73)
    t = t * p.LFZO  # as TNO's dteval (MFeval)
    t = t * reduction_smooth
    Mzr = Mzr * reduction_smooth
    if p.is_mf52:
        Mz = -t * (Fy - SVyk_g0) + Mzr + s * Fx  # MF-Tyre 5.2 manual
    else:
        Mz = -t * Fy_prime + Mzr + s * Fx  # (4.E71), (4.E72)
    return Mz, t, Mzr


def mx(p, Fz, gamma, dpi, Fy):
    """Overturning moment, Besselink draft eq. (49) with QSX12..QSX14 (MFeval)."""
    # below FZMIN MFeval scales the load by (Fz/FZMIN)^2
    Fz = where(Fz < p.FZMIN, Fz * (Fz * p.inv_FZMIN) ** 2, Fz)
    Fz0 = p.FNOMIN
    return (p.UNLOADED_RADIUS * Fz * p.LMX
            * (p.QSX1 * p.LVMX - p.QSX2 * gamma * (1.0 + p.PPMX1 * dpi) - p.QSX12 * gamma * abs(gamma)
               + p.QSX3 * Fy / Fz0
               + p.QSX4 * cos(p.QSX5 * atan((p.QSX6 * Fz / Fz0) ** 2))
               * sin(p.QSX7 * gamma + p.QSX8 * atan(p.QSX9 * Fy / Fz0))
               + p.QSX10 * atan(p.QSX11 * Fz / Fz0) * gamma)
            + p.UNLOADED_RADIUS * Fy * p.LMX * (p.QSX13 + p.QSX14 * abs(gamma)))  # (49)


def my(p, uFz, ukappa, gamma, Vx, P, Fx):
    """Rolling resistance moment (A48; MF 5.2 manual), with MFeval's low-speed shaping."""
    Fz = where(uFz < p.FZMIN, uFz * (uFz * p.inv_FZMIN), uFz)  # MFeval: linear scaling below FZMIN
    Fz0 = p.FNOMIN
    V_ratio = Vx / p.LONGVL
    if p.is_mf52:
        My = -p.UNLOADED_RADIUS * Fz * p.LMY * (p.QSY1 + p.QSY2 * (Fx / Fz0) + p.QSY3 * abs(V_ratio)
                                                 + p.QSY4 * V_ratio ** 4)
    else:
        My = (-p.UNLOADED_RADIUS * Fz0 * p.LMY
              * (p.QSY1 + p.QSY2 * (Fx / Fz0) + p.QSY3 * abs(V_ratio) + p.QSY4 * V_ratio ** 4
                 + (p.QSY5 + p.QSY6 * (Fz / Fz0)) * gamma * gamma)
              * ((Fz / Fz0) ** p.QSY7 * (P / p.NOMPRES) ** p.QSY8))  # (A48)
    My = where(Vx < 0.0, -My, My)
    # MFeval's low-speed model: My fades in with sin() around kappa = -1 and flips beyond it
    high_limit = p.VXLOW * safe_inverse(abs(Vx)) - 1.0
    low_limit = -1.0 - p.VXLOW - high_limit
    in_band = (ukappa >= low_limit) & (ukappa <= high_limit)
    if any_(in_band):
        reduction = ((PI / 2.0) * (ukappa + 1.0)) / (high_limit + 1.0)  # linear from (-1, 0) to (high, pi/2)
        My = where(in_band, My * sin(where(in_band, reduction, 0.0)), My)
    My = where(ukappa < low_limit, -My, My)
    return where(Vx == 0.0, 0.0, My)


def safe_inverse(x):
    """1/x with 1/0 = inf (no exception on the scalar path)."""
    return where(x == 0.0, INF, 1.0 / where(x == 0.0, 1.0, x))
