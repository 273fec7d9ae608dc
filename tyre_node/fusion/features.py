"""Feature building for the learned fusion (pure numpy: the node's torch-free hot path uses it too).

A sample is one wheel state: the operating point (kappa, alpha, gamma, phit, Fz, Vx, p, road
friction), the relaxed (transient) slips kappa', alpha' the physics carried to this state, and the
Magic Formula (the refit MF when the checkpoint carries one, `refit.py`) and brush outputs (Fx, Fy,
Mz). The relaxation lag kappa - kappa' and tan(alpha) - tan(alpha') (friction-relative, saturating
like the slips) tells the network how far from steady state the tyre is (docs/FUSION.md, item 2).

Everything is made friction-relative before it reaches the network: every force is divided by
the force scale S = max(mu_road * Fz, FORCE_SCALE_FLOOR), every moment by S * R0 (R0 = the .tir's
UNLOADED_RADIUS), and the slips enter as kappa / mu_road and tan(alpha) / mu_road (mu_road floored
at MU_FLOOR). Why: with the MF's road-friction scaling (LMUX, LMUY times mu_road) the peak scales
with mu while the slip stiffness does not, so F / (mu Fz) is, to first order, one function of
slip / mu for every friction level, for the real tyre and for both models alike. Road friction
therefore enters through these ratios only, not as a feature of its own: a network that saw dry
and snow roads then transfers to a wet road it never saw, which is what the held-out evaluation
checks, instead of extrapolating in a raw mu input. The slip ratios are then compressed,
atan(ratio / SLIP_SCALE): beyond the force peak a tyre saturates, and so do these features, so a
slip larger than any in training (a locked wheel on ice) looks like the largest slips trained on.

The forward speed Vx is deliberately not a feature: the tyre forces do not depend on it once the
slips are known (its effect on the transient is in the relaxed slips), and as an input it let the
network learn spurious speed trends from the manoeuvres (a braking run always slows down).

Each feature has a *parity*: which slip mirror flips its sign.
- "k": the longitudinal mirror kappa -> -kappa (flips kappa and the models' Fx);
- "a": the lateral mirror alpha, gamma, phit -> - (flips the models' Fy and Mz);
- "":  even under both (load, speed, pressure, road friction).
The network's symmetric part uses the parities to be exactly equivariant under both mirrors; an
asymmetric head under a prior lets the data add what a real tyre's offsets need (see `network.py`).
Odd features are normalised without centring (scale only), so that normalising commutes with the
mirrors; even features are centred and scaled.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from tyre_node.contract import FORCE_CHANNELS

# The operating-point channels a sample carries, in this order (SI, ISO-W).
OPERATING_POINT: tuple[str, ...] = ("Fz", "kappa", "alpha", "gamma", "Vx", "P", "phit", "road_friction")

# The network's input features, in this order, with their mirror parity.
FEATURES: tuple[str, ...] = (
    "kappa_mu", "tan_alpha_mu", "kappa_relaxed_mu", "tan_alpha_relaxed_mu", "gamma", "phit", "Fz_rel", "P_rel",
    "pacejka_Fx_n", "pacejka_Fy_n", "pacejka_Mz_n", "brush_Fx_n", "brush_Fy_n", "brush_Mz_n",
    "kappa_lag_mu", "tan_alpha_lag_mu",
)
FEATURE_PARITY: dict[str, str] = {
    "kappa_mu": "k", "tan_alpha_mu": "a", "kappa_relaxed_mu": "k", "tan_alpha_relaxed_mu": "a",
    "gamma": "a", "phit": "a",
    "Fz_rel": "", "P_rel": "",
    "pacejka_Fx_n": "k", "pacejka_Fy_n": "a", "pacejka_Mz_n": "a",
    "brush_Fx_n": "k", "brush_Fy_n": "a", "brush_Mz_n": "a",
    "kappa_lag_mu": "k", "tan_alpha_lag_mu": "a",
}
# The fused outputs and their parity: Fx is odd in kappa, Fy and Mz are odd in the lateral slips.
OUTPUTS: tuple[str, ...] = FORCE_CHANNELS
OUTPUT_PARITY: dict[str, str] = {"Fx": "k", "Fy": "a", "Mz": "a"}

# Below this force scale (N) the normalisation would divide by ~0 (unloaded wheel, mu = 0).
FORCE_SCALE_FLOOR = 1.0
# The road friction the slips are divided by never goes below this (a mu = 0 road stays finite).
MU_FLOOR = 0.05
# Friction-relative slip at which the slip features bend over (about where the forces peak).
SLIP_SCALE = 0.1
# Even features whose spread is below this are only centred (e.g. a constant pressure).
SCALE_FLOOR = 1e-6


@dataclass(frozen=True)
class TyreConstants:
    """The .tir values the features are made relative to (stored in the checkpoint)."""
    FNOMIN: float  # nominal load (N)
    R0: float      # unloaded radius (m)
    NOMPRES: float  # nominal pressure (Pa)

    @classmethod
    def from_tir(cls, tp: Any) -> "TyreConstants":
        """From a `TyreProperties` (INFLPRES when NOMPRES is absent, as the MF does)."""
        nompres = float(tp.get("NOMPRES", 0.0)) or float(tp.get("INFLPRES", 0.0)) or 2.2e5
        return cls(float(tp["FNOMIN"]), float(tp["UNLOADED_RADIUS"]), nompres)


def mirror_signs(parities: tuple[str, ...] | list[str], flip_k: bool, flip_a: bool) -> np.ndarray:
    """+1/-1 per entry: the sign each entry takes under the chosen mirror(s)."""
    return np.array([-1.0 if (p == "k" and flip_k) or (p == "a" and flip_a) else 1.0 for p in parities])


# The four elements of the mirror group Z2 x Z2: identity, kappa mirror, lateral mirror, both.
MIRRORS: tuple[tuple[bool, bool], ...] = ((False, False), (True, False), (False, True), (True, True))
FEATURE_SIGNS = np.stack([mirror_signs([FEATURE_PARITY[f] for f in FEATURES], k, a) for k, a in MIRRORS])
OUTPUT_SIGNS = np.stack([mirror_signs([OUTPUT_PARITY[o] for o in OUTPUTS], k, a) for k, a in MIRRORS])
# The network's raw outputs: an additive correction per channel (odd like the channel) and a gain
# on the Magic Formula per channel (even: F_MF already carries the channel's parity).
NET_OUTPUTS: tuple[str, ...] = ("dFx", "dFy", "dMz", "gain_Fx", "gain_Fy", "gain_Mz")
NET_OUTPUT_SIGNS = np.concatenate([OUTPUT_SIGNS, np.ones_like(OUTPUT_SIGNS)], axis=1)
# The ensemble's default size and the default weight of the symmetry prior (`network.py`); here
# because the torch-free CLI shows them in its --help.
DEFAULT_MEMBERS = 4
DEFAULT_ASYMMETRY_PRIOR = 0.1


def fxfymz(forces: Any) -> np.ndarray:
    """(…, 6) wrench or (…, 3) (Fx, Fy, Mz) -> (…, 3) (Fx, Fy, Mz), float."""
    arr = np.asarray(forces, float)
    if arr.shape[-1] == 6:
        return arr[..., [0, 1, 5]]
    if arr.shape[-1] == 3:
        return arr
    raise ValueError(f"model output must have 6 (wrench) or 3 (Fx, Fy, Mz) entries, got {arr.shape[-1]}")


def force_scale(Fz: np.ndarray, road_friction: np.ndarray) -> np.ndarray:
    """S = max(mu_road * Fz, FORCE_SCALE_FLOOR) in N: the unit of every force feature and correction."""
    return np.maximum(np.asarray(road_friction, float) * np.asarray(Fz, float), FORCE_SCALE_FLOOR)


def slip_feature(slip: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """atan(slip / (max(mu, MU_FLOOR) * SLIP_SCALE)): a friction-relative, saturating slip (odd)."""
    return np.arctan(np.asarray(slip, float) / (np.maximum(np.asarray(mu, float), MU_FLOOR) * SLIP_SCALE))


def build_features(op: Mapping[str, np.ndarray], pacejka: np.ndarray, brush: np.ndarray,
                   relaxed: np.ndarray, consts: TyreConstants) -> np.ndarray:
    """Raw (un-normalised) features, shape (N, len(FEATURES)), float64.

    `op` maps each OPERATING_POINT name to an (N,) array (or scalar); `pacejka` and `brush` are
    (N, 3) arrays of (Fx, Fy, Mz) in N and N*m; `relaxed` is (N, 2): kappa', alpha' (rad).
    """
    Fz = np.asarray(op["Fz"], float)
    S = force_scale(Fz, op["road_friction"])
    pac = np.asarray(pacejka, float).reshape(-1, 3)
    bru = np.asarray(brush, float).reshape(-1, 3)
    n = pac.shape[0]
    moment_scale = S * consts.R0
    mu = op["road_friction"]
    rel = np.asarray(relaxed, float).reshape(-1, 2)
    cols = [
        slip_feature(op["kappa"], mu), slip_feature(np.tan(np.asarray(op["alpha"], float)), mu),
        slip_feature(rel[:, 0], mu), slip_feature(np.tan(rel[:, 1]), mu), op["gamma"], op["phit"],
        Fz / consts.FNOMIN, np.asarray(op["P"], float) / consts.NOMPRES,
        pac[:, 0] / S, pac[:, 1] / S, pac[:, 2] / moment_scale,
        bru[:, 0] / S, bru[:, 1] / S, bru[:, 2] / moment_scale,
        # the relaxation lag: the slips' distance from their relaxed values, which sets the transient's
        # rate (d kappa'/dt = (Vx / sigma_kappa)(kappa - kappa')) without a history state
        slip_feature(np.asarray(op["kappa"], float) - rel[:, 0], mu),
        slip_feature(np.tan(np.asarray(op["alpha"], float)) - np.tan(rel[:, 1]), mu),
    ]
    return np.stack([np.broadcast_to(np.asarray(c, float), (n,)) for c in cols], axis=1)


@dataclass(frozen=True)
class Normalisation:
    """z = (x - center) / scale per feature; center is 0 for mirror-odd features."""
    center: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, features: np.ndarray) -> "Normalisation":
        """Fit on training features: odd features get RMS scale and no centre."""
        x = np.asarray(features, float)
        odd = np.array([FEATURE_PARITY[f] != "" for f in FEATURES])
        center = np.where(odd, 0.0, x.mean(axis=0))
        spread = np.where(odd, np.sqrt(np.mean(x ** 2, axis=0)), x.std(axis=0))
        return cls(center, np.where(spread > SCALE_FLOOR, spread, 1.0))
