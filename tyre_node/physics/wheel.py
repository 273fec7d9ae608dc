"""One wheel's Magic Formula + transient brush evaluation: THE evaluator shared by the node and
the trainer, so both compute the same thing from the same inputs.

Per state sample (in stamp order) at stamp t_n:

1. steady-state Magic Formula at the input (Fz, kappa, alpha, gamma, phit, Vx, P, omega, road
   friction) -> r. It also gives the relaxation lengths (r.sigmax, r.sigmay; MF 6.1 sigma = K/C)
   and the brush twin's parameters at that load (r.Kxk, r.Kya, r.a2, r.mux, r.muy);
2. the slip state relaxes over dt = t_n - t_{n-1} (:mod:`tyre_node.physics.transient`, exact
   exponential step, inputs held at the new sample); the state restarts steady at the input
   on the first sample, when the stamp goes backwards, or after a gap longer than max_gap_s;
3. brush = :func:`~tyre_node.physics.brush.brush_forces` on the relaxed slips (transient brush)
   with the MF twin's parameters (``brush="derived"``) or explicit :class:`BrushParams`;
4. pacejka = r, or with ``pacejka_transient=True`` the Magic Formula again at the relaxed slips.

Outputs are wrench-ordered 6-tuples (Fx, Fy, Fz, Mx, My, Mz), ISO-W, SI. The brush model
describes neither overturning nor rolling-resistance moment: its Mx and My are 0, and its Fz is
the load it was evaluated at (the input Fz, negative taken as 0).

Relaxation lengths are magnitudes: |r.sigmax|, |r.sigmay| (or the explicit pair): sigma0. With
``relaxation="linear"`` (the default) they are used as they are. With ``relaxation="nonlinear"`` they are
the simulator plant's class of model (`physics.transient`, module docstring): Pacejka's non-linear
(chord) relaxation length sigma = sigma0 * chord_share(F, K, slip), and sigma_kappa faded out below
``relaxation_fade_speed``, each step solved with the input moving linearly from the previous sample to
this one (first-order hold, `physics.transient`: the plant's inputs move between the published
samples). The chord share belongs to the relaxed state; to keep the trainer's replay
one vectorised scan it is taken at the slips of the *linear* relaxation (carried alongside, its own
state), through one more MF point (Fx, Fy, Kxk, Kya) there, and one at zero slip for the centred chord of
sigma_kappa (`physics.transient`, module docstring): two passes of the same exact step. Measured
against the plant's sequential form (share at the previous relaxed state, a python loop) on the medium
suite's test bags (docs/FUSION.md, 2026-12-18, "The node's slip relaxation against the plant's"): within
0.03 of its Fx excess ratio on 15 of 16 fold groups (0.045 on one); the share at the input slip instead
(free, no MF point) lost up to 0.06 on the dry folds, and its lateral form made Fy 1.5-1.75x worse
there. The plant's low-speed damping (k_Vlow) is not modelled: at the publish rate it made Fx worse on
12 of those 16 groups, equal on 3.

``relaxation_scale`` (s_kappa, s_alpha) multiplies sigma0: a learned fusion's checkpoint may name one,
fitted on its training bags (`fusion.relaxation_scale`). The node then carries a second slip state at
that scale for the fused path only (`step`'s `fusion_model`; `WheelOutput.fusion_slips`), while
force/pacejka and force/brush stay at sigma0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping, NamedTuple

import numpy as np

from .brush import BrushParams, brush_forces, brush_params_from_mf, brush_point, twin_point
from .mf import WHEEL_OUTPUTS
from .transient import (
    DEFAULT_FADE_SPEED,
    RELAXATIONS,
    ZERO_SLIP_OUTPUTS,
    chord_share,
    chord_share_point,
    low_speed_share,
    low_speed_share_point,
    relax_point,
    relax_sequence,
)

Wrench = tuple[float, float, float, float, float, float]

DEFAULT_MAX_GAP_S = 0.5
# what the non-linear relaxation length needs of the MF at the linear pass's slips (one tuple object:
# `evaluate_point` is cheapest when it sees the same one each call)
CHORD_OUTPUTS: tuple[str, ...] = ("Fx", "Fy", "Kxk", "Kya")


@dataclass(frozen=True)
class WheelModel:
    """Immutable description of how a wheel is evaluated (safe to swap atomically).

    mf: a MagicFormula (its use_mode is the model's), or what evaluates like one (fit's VariedMF).
    brush: "derived" (the MF twin at each load) or explicit scalar BrushParams.
    pacejka_transient: evaluate the Magic Formula on the relaxed slips too.
    relaxation_lengths: (sigma_kappa, sigma_alpha) [m]; None takes the MF's sigmax, sigmay.
    max_gap_s: a stamp gap longer than this restarts the slip state.
    static_ratio: static / sliding friction of the derived brush twin (1 = one coefficient).
    relaxation: "linear" (sigma0 as it is) or "nonlinear" (chord share and low-speed fade, module docstring).
    relaxation_fade_speed: m/s, below it sigma_kappa fades out (nonlinear only).
    relaxation_scale: (s_kappa, s_alpha), factors on sigma0 (module docstring).
    """

    mf: Any
    brush: Literal["derived"] | BrushParams = "derived"
    pacejka_transient: bool = False
    relaxation_lengths: tuple[float, float] | None = None
    max_gap_s: float = DEFAULT_MAX_GAP_S
    static_ratio: float = 1.0
    relaxation: Literal["linear", "nonlinear"] = "linear"
    relaxation_fade_speed: float = DEFAULT_FADE_SPEED
    relaxation_scale: tuple[float, float] = (1.0, 1.0)
    default_vx: float = field(init=False)
    default_pressure: float = field(init=False)
    _brush_point_params: tuple[float, ...] | None = field(init=False, repr=False)
    _max_gap_ns: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        tp = self.mf.tp  # a MagicFormula's (or fit's VariedMF's) tyre properties
        object.__setattr__(self, "default_vx", float(tp["LONGVL"]))
        object.__setattr__(self, "default_pressure", float(tp["INFLPRES"]))
        if isinstance(self.brush, BrushParams):
            values = tuple(np.asarray(getattr(self.brush, k), dtype=float)
                           for k in ("cpx", "cpy", "a", "mu_x", "mu_y", "static_ratio"))
            if any(v.ndim != 0 for v in values):
                raise ValueError("explicit brush parameters of a wheel model must be scalars")
            object.__setattr__(self, "_brush_point_params", tuple(float(v) for v in values))
        elif self.brush == "derived":
            object.__setattr__(self, "_brush_point_params", None)
        else:
            raise ValueError(f"brush must be 'derived' or BrushParams, got {self.brush!r}")
        if self.relaxation_lengths is not None:
            lengths = tuple(float(v) for v in self.relaxation_lengths)
            if len(lengths) != 2 or not all(math.isfinite(v) and v >= 0.0 for v in lengths):
                raise ValueError("relaxation_lengths must be two finite lengths >= 0 m, "
                                 f"got {self.relaxation_lengths!r}")
            object.__setattr__(self, "relaxation_lengths", lengths)
        if not (math.isfinite(self.max_gap_s) and self.max_gap_s > 0.0):
            raise ValueError(f"max_gap_s must be > 0, got {self.max_gap_s!r}")
        object.__setattr__(self, "_max_gap_ns", self.max_gap_s * 1e9)
        if not (math.isfinite(self.static_ratio) and self.static_ratio >= 1.0):
            raise ValueError(f"static_ratio must be >= 1, got {self.static_ratio!r}")
        if self.relaxation not in RELAXATIONS:
            raise ValueError(f"relaxation must be one of {RELAXATIONS}, got {self.relaxation!r}")
        if not (math.isfinite(self.relaxation_fade_speed) and self.relaxation_fade_speed >= 0.0):
            raise ValueError("relaxation_fade_speed must be a finite speed >= 0 m/s, "
                             f"got {self.relaxation_fade_speed!r}")
        scale = tuple(float(v) for v in self.relaxation_scale)
        if len(scale) != 2 or not all(math.isfinite(v) and v > 0.0 for v in scale):
            raise ValueError(f"relaxation_scale must be two finite factors > 0, got {self.relaxation_scale!r}")
        object.__setattr__(self, "relaxation_scale", scale)

    def sigma0(self, sigmax: Any, sigmay: Any) -> tuple[Any, Any]:
        """(sigma_kappa, sigma_alpha) before the non-linear share: the explicit lengths or |MF sigma|, scaled."""
        s_kappa, s_alpha = self.relaxation_scale
        if self.relaxation_lengths is None:
            return abs(sigmax) * s_kappa, abs(sigmay) * s_alpha
        return self.relaxation_lengths[0] * s_kappa, self.relaxation_lengths[1] * s_alpha

    @property
    def use_mode(self) -> int:
        return int(self.mf.use_mode)

    @classmethod
    def from_tir(cls, path: str | Path, use_mode: int = 111, **options: Any) -> "WheelModel":
        """Read a .tir file and build its wheel model (options as the constructor's)."""
        from .mf import MagicFormula
        from .tir import read_tir
        return cls(MagicFormula(read_tir(path), use_mode=use_mode), **options)


class WheelInput(NamedTuple):
    """One state sample (SI, radians). Vx / P None take the .tir's LONGVL / INFLPRES.

    A NamedTuple, not a dataclass: it is built once per message on the node's hot path, and
    a frozen dataclass costs several microseconds to construct.
    """

    Fz: float
    kappa: float
    alpha: float
    gamma: float = 0.0
    Vx: float | None = None
    P: float | None = None
    phit: float = 0.0
    road_friction: float = 1.0
    omega: float | None = None


@dataclass(slots=True)
class WheelState:
    """A wheel's carried state: relaxed slips (and, for the non-linear relaxation, the linear pass's)
    and the stamp of the last sample."""

    kappa: float = 0.0
    tan_alpha: float = 0.0
    last_stamp_ns: int | None = None
    kappa_linear: float = 0.0
    tan_alpha_linear: float = 0.0
    kappa_input: float = 0.0        # the previous sample's inputs (the first-order hold of the non-linear form)
    tan_alpha_input: float = 0.0
    fusion: "WheelState | None" = None   # the fused path's own slip state (`step`'s fusion_model)
    fusion_model: Any = None             # the WheelModel `fusion` belongs to

    def reset(self) -> None:
        """The next sample restarts steady at its own input."""
        self.last_stamp_ns = None
        self.fusion = None


class WheelOutput(NamedTuple):
    """One sample's results: wrenches (Fx, Fy, Fz, Mx, My, Mz), the MF limit flag, relaxed slips, and
    the relaxed (kappa, alpha) the fused path sees (the relaxed slips, or those at a `fusion_model`'s scale)."""

    pacejka: Wrench
    brush: Wrench
    limited: bool
    kappa_relaxed: float
    alpha_relaxed: float
    restarted: bool
    fusion_slips: tuple[float, float]


def _wrench(r: Any) -> Wrench:
    return (float(r.Fx), float(r.Fy), float(r.Fz), float(r.Mx), float(r.My), float(r.Mz))


def step(model: WheelModel, state: WheelState, inp: WheelInput, stamp_ns: int,
         fusion_model: WheelModel | None = None) -> WheelOutput:
    """Evaluate one state sample of one wheel and advance its state (the node's hot path). With
    `fusion_model` (the same MF, another relaxation scale) `state.fusion` is relaxed by it as well,
    for `fusion_slips`."""
    vx = model.default_vx if inp.Vx is None else inp.Vx
    pressure = model.default_pressure if inp.P is None else inp.P
    mf = model.mf
    r = mf.evaluate_point(inp.Fz, inp.kappa, inp.alpha, inp.gamma, inp.phit, vx, pressure,
                          inp.omega, inp.road_friction, outputs=WHEEL_OUTPUTS)
    tan_alpha = math.tan(inp.alpha)
    kappa_t, tan_t, restarted = _relax(model, state, inp, tan_alpha, vx, pressure, r, stamp_ns)
    alpha_t = math.atan(tan_t)
    if fusion_model is None:
        fusion_slips = (kappa_t, alpha_t)
    else:
        if state.fusion is None or state.fusion_model is not fusion_model:
            state.fusion, state.fusion_model = WheelState(), fusion_model
        kappa_f, tan_f, _ = _relax(fusion_model, state.fusion, inp, tan_alpha, vx, pressure, r, stamp_ns)
        fusion_slips = (kappa_f, math.atan(tan_f))

    if model._brush_point_params is None:
        cpx, cpy, a, mu_x, mu_y = twin_point(r.Kxk, r.Kya, r.a2, r.mux, r.muy)
        ratio = model.static_ratio
    else:
        cpx, cpy, a, mu_x, mu_y, ratio = model._brush_point_params
    load = inp.Fz if inp.Fz > 0.0 else 0.0
    bfx, bfy, bmz = brush_point(cpx, cpy, a, mu_x, mu_y, ratio, load, kappa_t, alpha_t)

    limited = bool(r.limited)
    if model.pacejka_transient:
        r = mf.evaluate_point(inp.Fz, kappa_t, alpha_t, inp.gamma, inp.phit, vx, pressure,
                              inp.omega, inp.road_friction, outputs=WHEEL_OUTPUTS)
        limited = limited or bool(r.limited)
    return WheelOutput(pacejka=_wrench(r), brush=(bfx, bfy, load, 0.0, 0.0, bmz), limited=limited,
                       kappa_relaxed=kappa_t, alpha_relaxed=alpha_t, restarted=restarted,
                       fusion_slips=fusion_slips)


def _relax(model: WheelModel, state: WheelState, inp: WheelInput, tan_alpha: float, vx: float, pressure: float,
           r: Any, stamp_ns: int) -> tuple[float, float, bool]:
    """Advance `state`'s relaxed slips to this sample (r: the MF at the input, for its sigma):
    (kappa', tan alpha', whether the state restarted)."""
    last = state.last_stamp_ns
    # restart steady: first sample, stamp backwards, or a gap longer than max_gap_s
    restarted = last is None or stamp_ns < last or (stamp_ns - last) > model._max_gap_ns
    if restarted or last is None:  # (restarted covers it; said again so the else knows `last` is set)
        kappa_t, tan_t = inp.kappa, tan_alpha
        state.kappa_linear, state.tan_alpha_linear = kappa_t, tan_t
        state.kappa_input, state.tan_alpha_input = kappa_t, tan_t
    else:
        dt = (stamp_ns - last) * 1e-9
        sigma_kappa, sigma_alpha = model.sigma0(r.sigmax, r.sigmay)
        if model.relaxation == "nonlinear":  # the linear pass, then sigma0 scaled at its slips (module docstring)
            k_in, t_in = state.kappa_input, state.tan_alpha_input
            kappa_l = relax_point(state.kappa_linear, inp.kappa, vx, dt, sigma_kappa, k_in)
            tan_l = relax_point(state.tan_alpha_linear, tan_alpha, vx, dt, sigma_alpha, t_in)
            state.kappa_linear, state.tan_alpha_linear = kappa_l, tan_l
            state.kappa_input, state.tan_alpha_input = inp.kappa, tan_alpha
            alpha_l = math.atan(tan_l)
            c = model.mf.evaluate_point(inp.Fz, kappa_l, alpha_l, inp.gamma, inp.phit, vx, pressure,
                                        inp.omega, inp.road_friction, outputs=CHORD_OUTPUTS)
            c0 = model.mf.evaluate_point(inp.Fz, 0.0, alpha_l, inp.gamma, inp.phit, vx, pressure,
                                         inp.omega, inp.road_friction, outputs=ZERO_SLIP_OUTPUTS)
            sigma_kappa *= chord_share_point(c.Fx, c.Kxk, kappa_l, c0.Fx) * low_speed_share_point(
                vx, model.relaxation_fade_speed)
            sigma_alpha *= chord_share_point(c.Fy, c.Kya, tan_l)
            kappa_t = relax_point(state.kappa, inp.kappa, vx, dt, sigma_kappa, k_in)
            tan_t = relax_point(state.tan_alpha, tan_alpha, vx, dt, sigma_alpha, t_in)
        else:
            kappa_t = relax_point(state.kappa, inp.kappa, vx, dt, sigma_kappa)
            tan_t = relax_point(state.tan_alpha, tan_alpha, vx, dt, sigma_alpha)
    state.kappa, state.tan_alpha, state.last_stamp_ns = kappa_t, tan_t, stamp_ns
    return kappa_t, tan_t, restarted


@dataclass(frozen=True)
class ReplayOutput:
    """replay() result, one row per sample: wrenches as (N, 6) arrays (Fx, Fy, Fz, Mx, My, Mz)."""

    pacejka: np.ndarray
    brush: np.ndarray
    limited: np.ndarray
    kappa_relaxed: np.ndarray
    alpha_relaxed: np.ndarray
    restarted: np.ndarray


_OPTIONAL_DEFAULTS = {"gamma": 0.0, "phit": 0.0, "road_friction": 1.0}


def replay(model: WheelModel, inputs: Mapping[str, Any], stamps_ns: Any) -> ReplayOutput:
    """Evaluate one wheel's time series (the trainer's path); equals :func:`step` run in order.

    inputs: arrays (or scalars) named like WheelInput's fields: Fz, kappa, alpha required;
    gamma, Vx, P, phit, road_friction, omega optional (same defaults as WheelInput).
    stamps_ns: int64 stamps in the order the node would receive them.
    """
    stamps = np.asarray(stamps_ns)
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        raise ValueError("stamps_ns must be a 1-D array of integer nanoseconds")
    n = stamps.shape[0]
    missing = [k for k in ("Fz", "kappa", "alpha") if k not in inputs]
    if missing:
        raise ValueError(f"replay inputs lack {missing}")
    unknown = set(inputs) - {"Fz", "kappa", "alpha", "gamma", "Vx", "P", "phit", "road_friction", "omega"}
    if unknown:
        raise ValueError(f"unknown replay inputs {sorted(unknown)}")
    if n == 0:
        empty = np.empty((0, 6))
        nothing = np.empty(0)
        return ReplayOutput(pacejka=empty, brush=empty.copy(), limited=np.empty(0, dtype=bool),
                            kappa_relaxed=nothing, alpha_relaxed=nothing.copy(),
                            restarted=np.empty(0, dtype=bool))

    def column(name: str, default: float) -> np.ndarray:
        value = inputs.get(name)
        value = default if value is None else value
        return np.broadcast_to(np.asarray(value, dtype=float), (n,))

    Fz, kappa, alpha = column("Fz", 0.0), column("kappa", 0.0), column("alpha", 0.0)
    gamma, phit, mu_road = (column(k, d) for k, d in _OPTIONAL_DEFAULTS.items())
    vx = column("Vx", model.default_vx)
    pressure = column("P", model.default_pressure)
    omega = None if inputs.get("omega") is None else column("omega", 0.0)
    mf = model.mf
    r = mf.evaluate(Fz, kappa, alpha, gamma, phit, vx, pressure, omega, mu_road, outputs=WHEEL_OUTPUTS)

    stamps = stamps.astype(np.int64)
    gaps = np.diff(stamps, prepend=stamps[:1])
    restarted = (gaps < 0) | (gaps > model._max_gap_ns)
    restarted[0] = True
    dt = np.where(restarted, 0.0, gaps * 1e-9)
    sigma_kappa, sigma_alpha = model.sigma0(r.sigmax, r.sigmay)
    if model.relaxation == "nonlinear":  # the linear pass, then sigma0 scaled at its slips (module docstring)
        kappa_l, alpha_l = relax_sequence(kappa, alpha, vx, dt, sigma_kappa, sigma_alpha, restart=restarted,
                                          first_order_hold=True)
        c = mf.evaluate(Fz, kappa_l, alpha_l, gamma, phit, vx, pressure, omega, mu_road, outputs=CHORD_OUTPUTS)
        c0 = mf.evaluate(Fz, np.zeros(n), alpha_l, gamma, phit, vx, pressure, omega, mu_road, outputs=ZERO_SLIP_OUTPUTS)
        sigma_kappa = (sigma_kappa * chord_share(c.Fx, c.Kxk, kappa_l, c0.Fx)
                       * low_speed_share(vx, model.relaxation_fade_speed))
        sigma_alpha = sigma_alpha * chord_share(c.Fy, c.Kya, np.tan(alpha_l))
    kappa_t, alpha_t = relax_sequence(kappa, alpha, vx, dt, sigma_kappa, sigma_alpha, restart=restarted,
                                      first_order_hold=model.relaxation == "nonlinear")

    params = model.brush if isinstance(model.brush, BrushParams) else brush_params_from_mf(r, model.static_ratio)
    load = np.maximum(Fz, 0.0)
    b = brush_forces(params, load, kappa_t, alpha_t)
    limited = np.asarray(r.limited, dtype=bool)
    if model.pacejka_transient:
        r = mf.evaluate(Fz, kappa_t, alpha_t, gamma, phit, vx, pressure, omega, mu_road,
                        outputs=WHEEL_OUTPUTS)
        limited = limited | np.asarray(r.limited, dtype=bool)
    zeros = np.zeros(n)
    pacejka = np.stack([np.broadcast_to(np.asarray(getattr(r, k), dtype=float), (n,))
                        for k in ("Fx", "Fy", "Fz", "Mx", "My", "Mz")], axis=1)
    brush = np.stack([b.Fx, b.Fy, load, zeros, zeros, b.Mz], axis=1)
    return ReplayOutput(pacejka=pacejka, brush=brush, limited=np.broadcast_to(limited, (n,)).copy(),
                        kappa_relaxed=kappa_t, alpha_relaxed=alpha_t, restarted=restarted)
