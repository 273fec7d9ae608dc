"""Turn slip (spin) weighting factors zeta0..zeta8, Pacejka (2012) section 4.3.3, as MFeval 4.0.

Used only with useMode units digit 2.

zeta7 = (2/pi)*acos(Mzp90/|Drp|) (4.101, MF-Tyre manual) leaves the reals when its argument r leaves
[-1, 1], which it often does (|r| ~ 12 is common with the MF 5.2 example file's default turn-slip
coefficients). MFeval 4.0 (Solver.calculateMz0) lets MATLAB's acos go complex, carries the complex
Cr = zeta7 through Mzr = Dr*cos(Cr*atan(Br*alpha_r_eq)) (4.E75) and reports real(Mz), real(Mzr).
`mz_zetas` returns zeta7 as its real and imaginary parts, zeta7 = Cr + i*Ci with
Cr = (2/pi)*acos(clip(r, -1, 1)) and |Ci| = (2/pi)*acosh(max(|r|, 1)), and `moments.mz` takes the real
part exactly: Re cos((Cr + i*Ci)*y) = cos(Cr*y)*cosh(Ci*y) (the sign of Ci does not matter, cosh is
even). That is what makes Mz and Mzr match MFeval in modes 112/212 (issue 13 item 5: before, r was
clamped to [-1, 1] and Mz differed from MFeval on ~2/3 of random MF 5.2 points).

Kzgr0 (4.99) is ported as MFeval 4.0 writes it, Fz*R0*(QDZ8*QDZ9*dfz + (QDZ10 + QDZ11*dfz*|gamma|))*LKZC,
a product where the camber term of Dr (4.E47) adds QDZ8 + QDZ9*dfz. Without QDZ10 (MF 5.2 files) it
vanishes at dfz = 0, so r and Mzr grow without bound near Fz = FNOMIN*LFZO (x/0 at it: MFeval Inf/NaN,
here about -3e161 through the 0/0 guard below). MFeval's formula, kept; flagged as `limited` wherever
zeta7 is complex (solver.py). Figures and reasons: docs/DESIGN.md, "Known defects of the reference".

One deliberate departure from MFeval remains: at phit = 0, r is 0/0 (MFeval's Mz is NaN there);
here the 0/0 reads as r = 0 (Cr = 1, Ci = 0), which makes turn-slip mode at phit = gamma = 0 equal the
non-turn-slip result.
"""
from __future__ import annotations

from collections import namedtuple

from ._xp import PI, acos, acosh, atan, cos_atan, maximum, minimum, sign, sign1, sin, sqrt, tan, where

_TINY = 1e-300

MzZetas = namedtuple("MzZetas", "zeta0 zeta2 zeta5 zeta6 zeta7 zeta7_imag zeta8")
"""The turn-slip factors of the aligning moment; all 1 (zeta7_imag 0) without turn slip (`no_spin`)."""


def no_spin():
    """MzZetas without turn slip (4.E31 ff. as written without the zetas)."""
    return MzZetas(1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0)


def spin(p, Fz, alpha, gamma, phit, Vx, omega):
    """Spin phi (4.76) and the camber reduction factor epsilon_gamma (4.90), MFeval parseInputs."""
    dfz = (Fz - p.Fz0_prime) / p.Fz0_prime  # (4.E2a)
    Vsy = -tan(alpha) * abs(Vx)
    V = sqrt(Vx * Vx + Vsy * Vsy)
    epsilon_gamma = p.PECP1 * (1.0 + p.PECP2 * dfz)  # (4.90)
    # singularity-protected speed (text p. 184): VXLOW with the sign of Vx below VXLOW
    Vc_prime = where(abs(Vx) < p.VXLOW, p.VXLOW * sign1(Vx), V)
    psi_dot = -phit * Vc_prime  # (4.75) rearranged
    phi = (1.0 / Vc_prime) * (psi_dot - (1.0 - epsilon_gamma) * omega * sin(gamma))  # (4.76), ISO z up
    return phi, epsilon_gamma


def zeta1(p, dfz, kappa, phi):
    """Peak Fx reduction by spin (4.105, 4.106)."""
    Bxp = p.PDXP1 * (1.0 + p.PDXP2 * dfz) * cos_atan(p.PDXP3 * kappa)  # (4.106)
    return cos_atan(Bxp * p.UNLOADED_RADIUS * phi)  # (4.105)


def zeta2_zeta3(p, dfz, alpha, phi):
    """Peak Fy reduction (4.77, 4.78) and cornering stiffness reduction (4.79) by spin."""
    R0 = p.UNLOADED_RADIUS
    zeta3 = cos_atan(p.PKYP1 * R0 * R0 * phi * phi)  # (4.79)
    Byp = p.PDYP1 * (1.0 + p.PDYP2 * dfz) * cos_atan(p.PDYP3 * tan(alpha))  # (4.78)
    R0_phi = R0 * abs(phi)
    zeta2 = cos_atan(Byp * (R0_phi + p.PDYP4 * sqrt(R0_phi)))  # (4.77)
    return zeta2, zeta3


def zeta4(p, limits, Fz, dfz, dpi, Vx, Kya, Kyg0, SVyg, phi, epsilon_gamma, zeta3):
    """Fy-alpha curve shift by spin: zeta4 = 1 + SHyp - SVyg/Kya' (4.80-4.89)."""
    Kya0 = (p.PKY1 * p.Fz0_prime * (1.0 + p.PPY1 * dpi)
            * sin(p.PKY4 * atan((Fz / p.Fz0_prime) / (p.PKY2 * (1.0 + p.PPY2 * dpi)))) * zeta3 * p.LKY)
    Kya_prime = Kya + p.EPSILON_K * sign1(Kya)  # (4.E39)
    Kya0_prime = Kya0 + p.EPSILON_K * sign1(Kya0)
    CHyp = p.PHYP1  # (4.85)
    DHyp = (p.PHYP2 + p.PHYP3 * dfz) * sign(Vx)  # (4.86)
    EHyp = p.PHYP4  # (4.87)
    if limits and EHyp > 1.0:
        EHyp = 1.0
    KyRp0 = Kyg0 / (1.0 - epsilon_gamma)  # (4.89)
    BHyp = KyRp0 / (CHyp * DHyp * Kya0_prime)  # (4.88)
    R0_phi = p.UNLOADED_RADIUS * phi
    SHyp = DHyp * sin(CHyp * atan(BHyp * R0_phi - EHyp * (BHyp * R0_phi - atan(BHyp * R0_phi)))) * sign(Vx)  # (4.80)
    return 1.0 + SHyp - SVyg / Kya_prime  # (4.84)


def mz_zetas(p, Fz, dfz, gamma, phit, phi, muy, Gyk, epsilon_gamma, zeta2):
    """The aligning moment's `MzZetas` in turn slip (4.83, 4.91-4.103 and the MF-Tyre manual).

    zeta7 is complex where |Mzp90/Drp| > 1, as in MFeval (module docstring): zeta7 here is its real
    part and zeta7_imag the imaginary part's size. zeta2 (4.77) is passed through.
    """
    R0 = p.UNLOADED_RADIUS
    zeta5 = cos_atan(p.QDTP1 * R0 * phi)  # (4.91)
    zeta6 = cos_atan(p.QBRP1 * R0 * phi)  # (4.102)
    Mzp_inf = p.QCRP1 * abs(muy) * R0 * Fz * sqrt(Fz / p.Fz0_prime) * p.LMP  # (4.95)
    Mzp_inf = where(Mzp_inf <= 0.0, 1e-6, Mzp_inf)  # MFeval: < 0 only, which is 0/0 at Fz = 0
    CDrp = p.QDRP1  # (4.96)
    DDrp = Mzp_inf / sin(0.5 * PI * CDrp)  # (4.94)
    Kzgr0 = Fz * R0 * (p.QDZ8 * p.QDZ9 * dfz + (p.QDZ10 + p.QDZ11 * dfz * abs(gamma))) * p.LKZC  # (4.99)
    BDrp = Kzgr0 / (CDrp * DDrp * (1.0 - epsilon_gamma))
    Drp = DDrp * sin(CDrp * atan(BDrp * R0 * phit))
    Mzp90 = Mzp_inf * (2.0 / PI) * atan(p.QCRP2 * R0 * abs(phit)) * Gyk  # (4.103)
    ratio = Mzp90 / (abs(Drp) + _TINY)  # 0/0 at phit = 0 reads as 0 (module docstring); x/0 as x/1e-300
    zeta7 = (2.0 / PI) * acos(minimum(maximum(ratio, -1.0), 1.0))  # real part of (2/pi)*acos(ratio)
    zeta7_imag = (2.0 / PI) * acosh(maximum(abs(ratio), 1.0))  # its imaginary part, 0 inside [-1, 1]
    zeta8 = 1.0 + Drp
    return MzZetas(0.0, zeta2, zeta5, zeta6, zeta7, zeta7_imag, zeta8)  # zeta0 = 0 (4.83)
