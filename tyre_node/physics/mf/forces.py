"""Longitudinal and lateral forces: pure slip (4.E9-4.E30) and combined slip (4.E50-4.E67).

Pacejka, Tire and Vehicle Dynamics, 3rd ed. (2012), appendix 3 / section 4.3.2, with MFeval 4.0's
choices (MF 5.2 branches from the MF-Tyre equation manual).
"""
from __future__ import annotations

from collections import namedtuple

from ._xp import atan, cos, cos_atan, exp, minimum, sign, sign1, sin, where
from .turnslip import zeta4 as turn_slip_zeta4

Lateral = namedtuple("Lateral", "Fy0 muy Kya By Cy SHy SVy")
"""Pure lateral slip: the force and the factors the aligning moment reuses (calculateFy0)."""


def fx0(p, limits, Fz, kappa, gamma, Vx, dfz, dpi, LMUX_star, zeta1, reduction_smooth):
    """Pure longitudinal slip force. Returns (Fx0, mux, Kxk)."""
    Cx = p.PCX1 * p.LCX  # (4.E11)
    mux = ((p.PDX1 + p.PDX2 * dfz) * (1.0 + p.PPX3 * dpi + p.PPX4 * dpi * dpi)
           * (1.0 - p.PDX3 * gamma * gamma) * LMUX_star)  # (4.E13)
    mux = where(Fz == 0.0, 0.0, mux)
    Dx = mux * Fz * zeta1  # (4.E12)
    Kxk = (Fz * (p.PKX1 + p.PKX2 * dfz) * exp(p.PKX3 * dfz)
           * (1.0 + p.PPX1 * dpi + p.PPX2 * dpi * dpi) * p.LKX)  # (4.E15)
    Bx = Kxk / (Cx * Dx + p.EPSILON_X * sign1(Dx))  # (4.E16)
    SHx = (p.PHX1 + p.PHX2 * dfz) * p.LHX * reduction_smooth  # (4.E17), low-speed reduced
    SVx = Fz * (p.PVX1 + p.PVX2 * dfz) * p.LVX * LMUX_star * zeta1 * reduction_smooth  # (4.E18)
    kappa_x = kappa + SHx  # (4.E10)
    Ex = (p.PEX1 + p.PEX2 * dfz + p.PEX3 * dfz * dfz) * (1.0 - p.PEX4 * sign(kappa_x)) * p.LEX  # (4.E14)
    if limits:
        Ex = minimum(Ex, 1.0)
    Bk = Bx * kappa_x
    Fx0 = Dx * sin(Cx * atan(Bk - Ex * (Bk - atan(Bk)))) + SVx  # (4.E9)
    Fx0 = where(Vx < 0.0, -Fx0, Fx0)  # running backwards
    return Fx0, mux, Kxk


def fy0(p, m, Fz, b, gamma_star, Vx, zeta2, zeta3, reduction_smooth, phi, epsilon_gamma):
    """Pure lateral slip force, a `Lateral`. b: the `inputs.Basic` quantities; gamma_star is given
    apart (the aligning moment also wants Fy0 at gamma* = 0)."""
    dfz, dpi, alpha_star, LMUY_star = b.dfz, b.dpi, b.alpha_star, b.LMUY_star
    Fz0_prime = p.Fz0_prime
    Kya = (p.PKY1 * Fz0_prime * (1.0 + p.PPY1 * dpi) * (1.0 - p.PKY3 * abs(gamma_star))
           * sin(p.PKY4 * atan((Fz / Fz0_prime) / ((p.PKY2 + p.PKY5 * gamma_star * gamma_star)
                                                   * (1.0 + p.PPY2 * dpi))))
           * zeta3 * p.LKY)  # (4.E25)
    SVyg = Fz * (p.PVY3 + p.PVY4 * dfz) * gamma_star * p.LKYC * LMUY_star * zeta2  # (4.E28)
    if p.is_mf52:
        # MF-Tyre 5.2 manual: camber stiffness from PHY3 and the camber shift of SVy
        Kya0 = p.PKY1 * Fz0_prime * sin(p.PKY4 * atan(Fz / (p.PKY2 * Fz0_prime))) * p.LKYC
        Kyg0 = (p.PHY3 * Kya0 + Fz * (p.PVY3 + p.PVY4 * dfz)) * p.LKYC
    else:
        Kyg0 = Fz * (p.PKY6 + p.PKY7 * dfz) * (1.0 + p.PPY5 * dpi) * p.LKYC  # (4.E30)
    if m.turn_slip:
        zeta0 = 0.0  # (4.83)
        zeta4 = turn_slip_zeta4(p, m.limits, Fz, dfz, dpi, Vx, Kya, Kyg0, SVyg, phi, epsilon_gamma, zeta3)
    else:
        zeta0 = 1.0
        zeta4 = 1.0
    if p.is_mf52:
        SHy = (p.PHY1 + p.PHY2 * dfz) * p.LHY + p.PHY3 * gamma_star * p.LKYC
    else:
        Kya_eps = Kya + p.EPSILON_K * sign1(Kya)
        SHy = (p.PHY1 + p.PHY2 * dfz) * p.LHY + ((Kyg0 * gamma_star - SVyg) / Kya_eps) * zeta0 + zeta4 - 1.0  # (4.E27)
    SVy = Fz * (p.PVY1 + p.PVY2 * dfz) * p.LVY * LMUY_star * zeta2 + SVyg  # (4.E29)
    SVy = SVy * reduction_smooth
    SHy = SHy * reduction_smooth
    alpha_y = alpha_star + SHy  # (4.E20)
    Cy = p.PCY1 * p.LCY  # (4.E21)
    muy = ((p.PDY1 + p.PDY2 * dfz) * (1.0 + p.PPY3 * dpi + p.PPY4 * dpi * dpi)
           * (1.0 - p.PDY3 * gamma_star * gamma_star) * LMUY_star)  # (4.E23)
    Dy = muy * Fz * zeta2  # (4.E22)
    Ey = ((p.PEY1 + p.PEY2 * dfz)
          * (1.0 + p.PEY5 * gamma_star * gamma_star - (p.PEY3 + p.PEY4 * gamma_star) * sign1(alpha_y))
          * p.LEY)  # (4.E24)
    if m.limits:
        Ey = minimum(Ey, 1.0)
    By = Kya / (Cy * Dy + p.EPSILON_Y * sign1(Dy))  # (4.E26)
    Ba = By * alpha_y
    Fy0 = Dy * sin(Cy * atan(Ba - Ey * (Ba - atan(Ba)))) + SVy  # (4.E19)
    if m.alpha_star:
        Fy0 = where(Vx < 0.0, -Fy0, Fy0)
    muy = where(Fz == 0.0, 0.0, muy)
    return Lateral(Fy0, muy, Kya, By, Cy, SHy, SVy)


def gxa(p, limits, kappa, alpha_star, gamma_star, dfz):
    """Combined slip weighting of Fx by alpha, G_xa (4.E51-4.E57)."""
    Cxa = p.RCX1  # (4.E55)
    Exa = p.REX1 + p.REX2 * dfz  # (4.E56)
    if limits:
        Exa = minimum(Exa, 1.0)
    SHxa = p.RHX1  # (4.E57)
    Bxa = (p.RBX1 + p.RBX3 * gamma_star * gamma_star) * cos_atan(p.RBX2 * kappa) * p.LXAL  # (4.E54)
    alpha_s = alpha_star + SHxa  # (4.E53)
    B0 = Bxa * SHxa
    Gxa0 = cos(Cxa * atan(B0 - Exa * (B0 - atan(B0))))  # (4.E52)
    Ba = Bxa * alpha_s
    return cos(Cxa * atan(Ba - Exa * (Ba - atan(Ba)))) / Gxa0  # (4.E51)


def gyk(p, limits, kappa, alpha_star, gamma_star, dfz):
    """Combined slip weighting of Fy by kappa, G_yk (4.E59-4.E65)."""
    SHyk = p.RHY1 + p.RHY2 * dfz  # (4.E65)
    Eyk = p.REY1 + p.REY2 * dfz  # (4.E64)
    if limits:
        Eyk = minimum(Eyk, 1.0)
    Cyk = p.RCY1  # (4.E63)
    Byk = (p.RBY1 + p.RBY4 * gamma_star * gamma_star) * cos_atan(p.RBY2 * (alpha_star - p.RBY3)) * p.LYKA  # (4.E62)
    kappa_s = kappa + SHyk  # (4.E61)
    B0 = Byk * SHyk
    Gyk0 = cos(Cyk * atan(B0 - Eyk * (B0 - atan(B0))))  # (4.E60)
    Bk = Byk * kappa_s
    return cos(Cyk * atan(Bk - Eyk * (Bk - atan(Bk)))) / Gyk0  # (4.E59)


def svyk(p, Fz, kappa, alpha_star, gamma_star, dfz, muy, zeta2, reduction_smooth):
    """kappa-induced side force SVyk (4.E66, 4.E67), low-speed reduced."""
    DVyk = muy * Fz * (p.RVY1 + p.RVY2 * dfz + p.RVY3 * gamma_star) * cos_atan(p.RVY4 * alpha_star) * zeta2  # (4.E67)
    return DVyk * sin(p.RVY5 * atan(p.RVY6 * kappa)) * p.LVYKA * reduction_smooth  # (4.E66)
