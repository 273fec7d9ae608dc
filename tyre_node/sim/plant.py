"""The plant: the simulator's "real" tyre, and the road it runs on.

Reality must differ from the node's models in known, documented ways, or the fusion has
nothing honest to learn. The plant is a Magic Formula from a .tir file with these
departures from the tyre the node evaluates (`PlantConfig`, all switchable):

1. **Scaling factors** (TNO user scaling, Pacejka TVD 4.3.2), by default
   LMUX 1.05, LMUY 0.93 (peak friction), LKX 1.10, LKY 0.88 (slip stiffnesses), LTR 1.15
   (pneumatic trail), so the real tyre grips a bit more longitudinally, less laterally, and
   has different stiffnesses and aligning moment. A different .tir (`tir_path`) is another knob.
2. **Transient slip**: first-order relaxation of kappa and tan(alpha) with the MF relaxation
   lengths sigma_kappa, sigma_alpha (`physics.transient.relax_point`). The published states
   carry the kinematic (unrelaxed) slips, as a vehicle sim would, so a steady-state model
   sees a lag it does not model. Low-speed slip model: sigma_kappa fades to zero below
   `relaxation_fade_speed` V_fade (5 m/s; share 0 up to V_fade/2, a cosine ramp to 1 at V_fade),
   so near standstill the longitudinal slip is steady-state. Why: the relaxation time
   sigma/|Vx| grows without bound as the car slows, while the wheel's spin time does not, so a
   locked wheel released at 2 m/s spun up long before the relaxed slip followed; it overshot
   to kappa = +1.5 and rang (reference Fx +2 kN in a braking run, issue 16). With the fade the
   locked-to-rolling transition is first order and cannot overshoot (`test/test_sim_release.py`).
3. **Road friction map** (`FrictionMap`): a mu scale over road position and time (dry, wet,
   a wet patch, mu-split left/right, a wet interval). The true value is published in the
   `road_friction` channel unless `hide_road_friction` is set, which makes the road an
   unobserved disturbance.
4. **Sensor noise** on the reference wrench only (white Gaussian, `noise_std`, per
   channel Fx, Fy, Fz, Mx, My, Mz). The vehicle is driven by the noise-free forces.

`PlantConfig.ideal()` switches all four off: the reference then equals the steady-state MF
of the same .tir evaluated at the published state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.physics.transient import (
    DEFAULT_FADE_SPEED,
    ZERO_SLIP_OUTPUTS,
    chord_share_point,
    decay_point,
    low_speed_share_point,
    relax_point,
)
from tyre_node.resources import default_tir_path

DEFAULT_SCALING: Mapping[str, float] = MappingProxyType(
    {"LMUX": 1.05, "LMUY": 0.93, "LKX": 1.10, "LKY": 0.88, "LTR": 1.15})
# Load-cell noise, 1 sigma: Fx, Fy, Fz (N), Mx, My, Mz (N m); a wheel force transducer class figure.
DEFAULT_NOISE_STD: tuple[float, ...] = (25.0, 25.0, 15.0, 2.0, 1.0, 2.0)
INF = math.inf


@dataclass(frozen=True)
class FrictionZone:
    """A rectangle in road position (m) and time (s) where the mu scale is `mu`."""

    mu: float
    x: tuple[float, float] = (-INF, INF)
    y: tuple[float, float] = (-INF, INF)
    t: tuple[float, float] = (-INF, INF)


@dataclass(frozen=True)
class FrictionMap:
    """Road mu scale: `base` everywhere, overridden by the last zone that contains the point."""

    base: float = 1.0
    zones: tuple[FrictionZone, ...] = ()

    def mu_at(self, x: float, y: float, t: float) -> float:
        """The mu scale at road position (x, y) and time t."""
        mu = self.base
        for z in self.zones:
            if z.t[0] <= t < z.t[1] and z.x[0] <= x < z.x[1] and z.y[0] <= y < z.y[1]:
                mu = z.mu
        return mu


ROADS: Mapping[str, tuple[FrictionMap, str]] = MappingProxyType({
    "dry": (FrictionMap(1.0), "dry asphalt, mu scale 1.0 everywhere"),
    "wet": (FrictionMap(0.7), "wet asphalt, mu scale 0.7 everywhere"),
    "snow": (FrictionMap(0.35), "packed snow, mu scale 0.35 everywhere"),
    "ice": (FrictionMap(0.15), "ice, mu scale 0.15 everywhere"),
    "wet_patch": (FrictionMap(1.0, (FrictionZone(0.5, x=(60.0, 100.0)),)),
                  "dry, with a 40 m wet patch (mu 0.5) at road x = 60..100 m"),
    "mu_split": (FrictionMap(1.0, (FrictionZone(0.3, y=(-INF, 0.3)),)),
                 "mu-split: dry (1.0) for road y >= 0.3 m (the left wheels at the start), ice (0.3) right of it"),
    "wet_interval": (FrictionMap(1.0, (FrictionZone(0.6, t=(10.0, 20.0)),)),
                     "dry, with a shower (mu 0.6 everywhere) from t = 10 s to 20 s"),
})


def road(name: str) -> FrictionMap:
    """The named road friction map; raises ValueError listing the names."""
    try:
        return ROADS[name][0]
    except KeyError:
        raise ValueError(f"unknown road {name!r}; choose one of: {', '.join(ROADS)}") from None


@dataclass(frozen=True)
class PlantConfig:
    """How the real tyre differs from the node's tyre. See the module docstring."""

    tir_path: str | None = None                      # None: the package default .tir
    scaling: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_SCALING))
    transient: bool = True
    noise_std: tuple[float, ...] = DEFAULT_NOISE_STD
    hide_road_friction: bool = False
    pressure: float | None = None                    # Pa; None: the file's INFLPRES
    use_mode: int = 111
    low_speed_damping: float = 3000.0                # N s/m, k_Vlow0 (transient only)
    low_speed_limit: float = 8.0                     # m/s, V_low: the damping fades out up to here
    relaxation_fade_speed: float = DEFAULT_FADE_SPEED  # m/s, V_fade: sigma_kappa fades to 0 below it (transient only)

    def __post_init__(self) -> None:
        if len(self.noise_std) != 6 or any(not (s >= 0 and math.isfinite(s)) for s in self.noise_std):
            raise ValueError("noise_std needs six finite values >= 0 (Fx, Fy, Fz, Mx, My, Mz)")
        for name, value in self.scaling.items():
            if not (isinstance(name, str) and name.startswith("L") and math.isfinite(value) and value >= 0):
                raise ValueError(f"bad scaling factor {name}={value}")

    @classmethod
    def ideal(cls, tir_path: str | None = None) -> "PlantConfig":
        """No mismatch at all: same .tir, no scaling, steady state, no noise."""
        return cls(tir_path=tir_path, scaling={}, transient=False, noise_std=(0.0,) * 6)

    def describe(self) -> dict:
        return {"tir": str(self.tir_path or default_tir_path()), "scaling": dict(self.scaling),
                "transient": self.transient, "noise_std": list(self.noise_std),
                "hide_road_friction": self.hide_road_friction, "pressure": self.pressure,
                "use_mode": self.use_mode, "low_speed_damping": self.low_speed_damping,
                "low_speed_limit": self.low_speed_limit, "relaxation_fade_speed": self.relaxation_fade_speed}


@dataclass
class TyreOutput:
    """One plant evaluation for all wheels (python lists, one entry per wheel: the step loop is scalar)."""

    rows: list[tuple[float, ...]]   # per wheel (Fx, Fy, Fz, Mx, My, Mz) in ISO-W
    re: list[float]                 # effective rolling radius, m
    rl: list[float]                 # loaded radius, m (lever arm of Fx about the axle)
    dfx_domega: list[float]         # N s/rad: how Fx of the next step moves with the wheel spin

    @property
    def wrench(self) -> np.ndarray:
        """(n, 6) array of the rows."""
        return np.array(self.rows, dtype=float)


class TyrePlant:
    """The real tyre for n wheels: MF (+ scaling) with relaxation and noise.

    Wheels are evaluated one by one through the MF's scalar fast path (`evaluate_point`): for
    four wheels it is several times faster than the array path.
    """

    def __init__(self, config: PlantConfig, n_wheels: int = 4) -> None:
        self.config = config
        path = Path(config.tir_path) if config.tir_path else default_tir_path()
        props = read_tir(path)
        if config.scaling:
            props = props.with_overrides(**dict(config.scaling))
        self.tir_path = path
        self.mf = MagicFormula(props, use_mode=config.use_mode)
        self.n = n_wheels
        self.pressure = float(config.pressure if config.pressure is not None else props.inflation_pressure)
        self.transient = config.transient
        self._kappa_state = [0.0] * n_wheels      # relaxed kappa'
        self._tan_state = [0.0] * n_wheels        # relaxed tan(alpha')
        self._started = False
        self._sigma_kappa = [0.0] * n_wheels
        self._sigma_alpha = [0.0] * n_wheels
        self._kxk = [0.0] * n_wheels              # zero-slip stiffness of the previous evaluation, N
        self._fx_point = self.mf.point_kernel(ZERO_SLIP_OUTPUTS)

    def evaluate(self, fz, kappa, alpha, gamma, vx, omega, mu, dt: float, re=None, dkappa_domega=None,
                 advance: bool = True) -> TyreOutput:
        """Advance the slip relaxation by dt and evaluate the tyre at the resulting slips.

        Arguments are per-wheel sequences. The relaxation is the exact exponential step of
        `physics.transient` (zero-order hold on the newest input) with the relaxation lengths
        of the previous evaluation; a fresh plant starts in the steady state of its first
        input, as the node's `physics.wheel.step` does.

        Low-speed damping: the relaxation-length model is almost undamped at low speed
        (damping ratio ~ |Vx|/(2 sigma omega_n)), so, as MF-Tyre does, a damping term is
        added to the longitudinal slip below V_low (Pacejka, TVD 3rd ed., ch. 7-8, k_Vlow):
        kappa_eff = kappa' + k_Vlow (omega Re - Vx)/Kxk, k_Vlow = k_Vlow0 (1 + cos(pi |Vx|/V_low))/2.
        `re` (the radius used for the kinematic slip) and `dkappa_domega` (d kappa/d omega of the
        kinematic slip) feed `dfx_domega`, which lets the integrator step the wheel implicitly.
        Below `relaxation_fade_speed` sigma_kappa is scaled by `physics.transient.low_speed_share_point` (module
        docstring, item 2).
        """
        n, rows, cfg = self.n, [], self.config
        re_out, rl, gain = ([0.0] * n for _ in range(3))
        relax = self.transient and advance
        for i in range(n):
            k_i, a_i, vx_i, om_i = float(kappa[i]), float(alpha[i]), float(vx[i]), float(omega[i])
            lag_share = 1.0                                   # d kappa'/d kappa over this step
            damping = 0.0
            if relax:
                t_i = math.tan(a_i)
                if self._started:
                    sigma_k = self._sigma_kappa[i] * low_speed_share_point(vx_i, cfg.relaxation_fade_speed)
                    lag_share = decay_point(vx_i, dt, sigma_k)[1]
                    k_i = relax_point(self._kappa_state[i], k_i, vx_i, dt, sigma_k)
                    t_i = relax_point(self._tan_state[i], t_i, vx_i, dt, self._sigma_alpha[i])
                self._kappa_state[i], self._tan_state[i] = k_i, t_i
                a_i = math.atan(t_i)
                if re is not None and abs(vx_i) < cfg.low_speed_limit and self._kxk[i] > 0:
                    damping = 0.5 * cfg.low_speed_damping * (1 + math.cos(math.pi * abs(vx_i) / cfg.low_speed_limit))
                    k_i += damping * (om_i * float(re[i]) - vx_i) / self._kxk[i]
            r = self.mf.evaluate_point(float(fz[i]), k_i, a_i, float(gamma[i]), 0.0, vx_i, self.pressure,
                                       om_i, float(mu[i]))
            rows.append((r.Fx, r.Fy, r.Fz, r.Mx, r.My, r.Mz))
            re_out[i], rl[i] = r.Re, r.Rl
            self._kxk[i] = abs(r.Kxk)
            if self.transient:  # only a relaxing plant uses the lengths: the zero-slip point costs an MF point
                # non-linear relaxation length (`physics.transient.chord_share_point`), at this step's relaxed
                # slips, the longitudinal chord from the force at zero slip
                fx_at_zero_slip = self._fx_point(float(fz[i]), 0.0, a_i, float(gamma[i]), 0.0, vx_i, self.pressure,
                                                 om_i, float(mu[i])).Fx
                self._sigma_kappa[i] = abs(r.sigmax) * chord_share_point(r.Fx, r.Kxk, k_i, fx_at_zero_slip)
                self._sigma_alpha[i] = abs(r.sigmay) * chord_share_point(r.Fy, r.Kya, math.tan(a_i))
            if dkappa_domega is not None:
                gain[i] = self._kxk[i] * lag_share * float(dkappa_domega[i]) + damping * float(re[i])
        if relax:
            self._started = True
        return TyreOutput(rows=rows, re=re_out, rl=rl, dfx_domega=gain)

    def prime(self, fz: np.ndarray, vx: np.ndarray, omega: np.ndarray, gamma: np.ndarray,
              mu: np.ndarray) -> TyreOutput:
        """Evaluate at zero slip without advancing the relaxation: sets the relaxation lengths."""
        zero = np.zeros(self.n)
        return self.evaluate(fz, zero, zero, gamma, vx, omega, mu, 0.0, advance=False)

    def measure(self, wrench: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The reference a force transducer would report: the true wrench plus white noise."""
        std = np.asarray(self.config.noise_std)
        if not std.any():
            return wrench.copy()
        return wrench + rng.standard_normal(wrench.shape) * std

