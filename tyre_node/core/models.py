"""The immutable model bundle: everything one message's evaluation needs, built from a
`NodeConfig` in full before it is swapped in (one reference assignment), so no output is ever
computed by a half-built model.

The physics is the shared evaluator `tyre_node.physics.wheel` (the trainer calls the same code);
this module only wires parameters to it and applies the selected fusion method.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Literal, Sequence

import numpy as np

from tyre_node import contract
from tyre_node.core.params import FUSION_METHODS, ConfigError, NodeConfig, resolve_model_path
from tyre_node.physics import blends, wheel
from tyre_node.physics.brush import BrushParams
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.state import ChannelDefaults, StateValues
from tyre_node.physics.tir import TirError, TyreProperties, read_tir

if TYPE_CHECKING:
    from tyre_node.fusion.inference import LearnedFusion

Six = tuple[float, float, float, float, float, float]
# fuse([(input, wheel output), ...]) -> (the fused wrenches, one per pair; their standard deviations,
# one per pair, or None when the method has no uncertainty): a batch, so that the learned fusion
# runs its network once for all the states of one wake-up
FuseFunction = Callable[[Sequence[tuple[StateValues, "wheel.WheelOutput"]]],
                        tuple[list[Six], "list[list[float]] | None"]]


@dataclass(frozen=True, slots=True)
class ModelInfo:
    """What the active bundle is, as diagnostics and the logs report it."""
    tir_name: str
    tir_sha256: str
    use_mode: int
    fusion_method: str
    brush_mode: str
    pacejka_transient: bool
    checkpoint_sha256: str
    version: int


class ModelBuildError(ValueError):
    """The parameters name a model that cannot be built; the message is the user-facing reason."""


@dataclass(frozen=True, slots=True)
class Physics:
    """The tyre models proper; reused unchanged by a switch that only touches fusion settings."""
    tyre: TyreProperties
    tir_path: Path
    mf: MagicFormula
    wheel_model: "wheel.WheelModel"


@dataclass(frozen=True, slots=True)
class ModelBundle:
    config: NodeConfig
    physics: Physics
    defaults: ChannelDefaults          # resolved: 0 speed / pressure replaced by the .tir's
    fuse: FuseFunction
    frame_ids: tuple[str, ...]
    info: ModelInfo                    # its version and checkpoint sha256 too
    # the learned fusion's own slip relaxation (its checkpoint's `relaxation_scale`); None: the wheel model's
    fusion_model: "wheel.WheelModel | None" = None

    def new_state(self) -> "wheel.WheelState":
        return wheel.WheelState()

    def step(self, state: "wheel.WheelState", v: StateValues, stamp_ns: int) -> "wheel.WheelOutput":
        """The Magic Formula and brush outputs for one state, and the slips the fusion sees; advances the
        wheel's transient state. `fuse` then gives the fused wrenches of a batch of these."""
        return wheel.step(self.physics.wheel_model, state, v, stamp_ns, self.fusion_model)


def fusion_function(cfg: NodeConfig, learned: "LearnedFusion | None" = None) -> FuseFunction:
    """The `fusion.method` as a function of a batch of (input, wheel output) pairs (see
    FuseFunction): one fused wrench per pair, and its standard deviation for the learned fusion (the
    other methods have none: None). The blends work component by component on python floats (the
    same IEEE operations as `physics.blends.linear_blend`, without the numpy round trip)."""
    method = cfg.fusion_method
    if method == "pacejka":
        return lambda pairs: ([out.pacejka for _, out in pairs], None)
    if method == "brush":
        return lambda pairs: ([out.brush for _, out in pairs], None)
    if method == "linear":
        w = cfg.linear_w
        u = 1.0 - w

        def linear(v: StateValues, out: wheel.WheelOutput) -> Six:
            p, b = out.pacejka, out.brush
            return (w * p[0] + u * b[0], w * p[1] + u * b[1], w * p[2] + u * b[2],
                    w * p[3] + u * b[3], w * p[4] + u * b[4], w * p[5] + u * b[5])
        return lambda pairs: ([linear(v, out) for v, out in pairs], None)
    if method == "sigmoid":
        s, c = cfg.sigmoid_s, cfg.sigmoid_c
        return lambda pairs: ([tuple(blends.sigmoid_blend(out.pacejka, out.brush, s, c).tolist())
                               for _, out in pairs], None)
    if method == "learned":
        if learned is None:
            raise ModelBuildError("fusion.method=learned needs fusion.checkpoint (a checkpoint "
                                  "written by `tyre train`, e.g. config/fusion/default.safetensors)")
        return _learned_function(learned, cfg.publish_std)
    raise ModelBuildError(f"unknown fusion.method {method!r}")


def _learned_function(learned: "LearnedFusion", publish_std: bool = True) -> FuseFunction:
    """The learned fusion corrects Fx, Fy and Mz; Fz, Mx and My are the Magic Formula's. Its standard
    deviation has all six components (`fusion.uncertainty`); None with `publish_std` off."""
    predict_many = learned.predict_many

    def fused(pairs: Sequence[tuple[StateValues, "wheel.WheelOutput"]]
              ) -> tuple[list[Six], list[list[float]] | None]:
        three, std = predict_many([(v, out.pacejka, out.brush, *out.fusion_slips) for v, out in pairs])
        return [(fx, fy, out.pacejka[2], out.pacejka[3], out.pacejka[4], mz)
                for (fx, fy, mz), (_, out) in zip(three, pairs, strict=True)], (std if publish_std else None)
    return fused


def load_learned(cfg: NodeConfig, profile_dirs: Sequence[Path], physics: Physics) -> "LearnedFusion":
    """Load and validate `fusion.checkpoint` for the physics' tyre (and the refit MF it carries, built
    on that tyre and evaluated as its wheel model evaluates the MF); ModelBuildError with the reason."""
    tyre = physics.tyre
    if not cfg.fusion_checkpoint:  # (fusion_function says so first; this keeps the contract by itself)
        raise ModelBuildError("fusion.method=learned needs a fusion.checkpoint")
    try:
        from tyre_node.fusion.inference import load_fusion
        path = resolve_model_path(cfg.fusion_checkpoint, profile_dirs, cfg.model_dirs)
        learned = load_fusion(path, physics.wheel_model)  # with the refit MF of its `mf_refit`, if any
    except Exception as exc:  # noqa: BLE001 - CheckpointError, OSError, ...: an untrusted file
        raise ModelBuildError(f"fusion.checkpoint: {exc}") from None
    trained_on = (learned.info.get("tyre") or {}) if isinstance(learned.info, dict) else {}
    sha = trained_on.get("sha256") if isinstance(trained_on, dict) else None
    if sha and sha != tyre.sha256:
        raise ModelBuildError(
            f"fusion.checkpoint {path.name} was trained for another tyre than the active one, "
            f"{tyre.name} ({tyre.sha256[:12]}); "
            "set fusion.method to linear, sigmoid, pacejka or brush, or fusion.checkpoint to one "
            "trained for this tyre (`tyre train`)")
    return learned


def build_physics(cfg: NodeConfig, profile_dirs: Sequence[Path], smoke_test: bool = True) -> Physics:
    """Build the tyre models; every failure (an untrusted .tir may make any step raise anything:
    OverflowError from absurd magnitudes, ...) becomes a ModelBuildError with the reason.
    `smoke_test` evaluates them once (`_smoke_test`), which compiles the MF kernel when numba's
    cache is empty; `build_bundle` does that last, once every cheaper check has passed."""
    try:
        physics = _build_physics(cfg, profile_dirs)
        if smoke_test:
            _smoke_test(physics)
        return physics
    except ModelBuildError:
        raise
    except Exception as exc:  # noqa: BLE001 - see docstring
        raise ModelBuildError(f"pacejka.tir_file {cfg.tir_file}: the model cannot be built: "
                              f"{type(exc).__name__}: {exc}") from None


def _build_physics(cfg: NodeConfig, profile_dirs: Sequence[Path]) -> Physics:
    try:
        tir_path = resolve_model_path(cfg.tir_file, profile_dirs, cfg.model_dirs)
        tyre = read_tir(tir_path)
    except TirError as exc:
        raise ModelBuildError(f"pacejka.tir_file: {exc.reason}") from None  # never the file's content
    except (ConfigError, OSError, UnicodeDecodeError) as exc:
        raise ModelBuildError(f"pacejka.tir_file: {exc}") from None
    try:
        mf = MagicFormula(tyre, use_mode=cfg.use_mode)
    except ValueError as exc:
        raise ModelBuildError(f"pacejka.use_mode={cfg.use_mode}: {exc}") from None
    try:
        brush: Literal["derived"] | BrushParams = (
            "derived" if cfg.brush_mode == "derived" else explicit_brush(cfg, mf, tyre))
        model = wheel.WheelModel(mf, brush=brush, pacejka_transient=cfg.pacejka_transient,
                                 max_gap_s=cfg.transient_max_gap,
                                 relaxation="nonlinear" if cfg.transient_relaxation == "nonlinear" else "linear")
    except (ValueError, TypeError) as exc:
        raise ModelBuildError(f"wheel model: {exc}") from None
    return Physics(tyre, tir_path, mf, model)


def explicit_brush(cfg: NodeConfig, mf: MagicFormula, tp: TyreProperties) -> BrushParams:
    """Explicit brush parameters are magnitudes; the stiffness signs follow the .tir's ISO-W
    convention (the signs of its slip stiffnesses Kxk, Kya at FNOMIN), like the derived twin."""
    cpx, cpy, a, mu_x, mu_y = cfg.brush_explicit
    r = mf.evaluate_point(float(tp["FNOMIN"]), 0.0, 0.0, 0.0, 0.0, float(tp["LONGVL"]), tp.inflation_pressure)
    return BrushParams(cpx=math.copysign(cpx, r.Kxk), cpy=math.copysign(cpy, r.Kya), a=a,
                       mu_x=mu_x, mu_y=mu_y)


def _smoke_test(physics: Physics, fuse: FuseFunction | None = None, defaults: ChannelDefaults | None = None) -> None:
    """Evaluate once at the nominal load (with `fuse`: at the resolved `defaults`, and fuse that),
    so that a tyre, or a fusion (a learned checkpoint may be non-finite), which builds but cannot
    run is refused."""
    tp = physics.tyre
    vx, pressure = ((float(tp["LONGVL"]), tp.inflation_pressure) if defaults is None
                    else (defaults.longitudinal_speed, defaults.pressure))
    probe = wheel.WheelInput(Fz=float(tp["FNOMIN"]), kappa=0.05, alpha=0.05, gamma=0.0, Vx=vx, P=pressure,
                             phit=0.0, road_friction=1.0, omega=None)
    what = tp.name if fuse is None else "fusion"
    try:
        out = wheel.step(physics.wheel_model, wheel.WheelState(), probe, 0)
        forces = np.r_[out.pacejka, out.brush] if fuse is None else np.asarray(fuse([(probe, out)])[0][0])
    except Exception as exc:  # noqa: BLE001 - whatever a hostile .tir or checkpoint makes the models raise
        raise ModelBuildError(f"{what}: evaluation at FNOMIN fails: {exc}") from None
    if not np.all(np.isfinite(forces)):
        raise ModelBuildError(f"{what}: evaluation at FNOMIN gives non-finite forces")


def resolved_defaults(cfg: NodeConfig, tp: TyreProperties) -> ChannelDefaults:
    """The `defaults.*` with 0 speed and 0 pressure meaning the .tir's LONGVL and INFLPRES."""
    raw = cfg.defaults_raw
    return dataclasses.replace(raw, longitudinal_speed=raw.longitudinal_speed or float(tp["LONGVL"]),
                               pressure=raw.pressure if raw.pressure > 0.0 else tp.inflation_pressure)


def checkpoint_sha256(cfg: NodeConfig, profile_dirs: Sequence[Path]) -> str:
    if not cfg.fusion_checkpoint:
        return ""
    from tyre_node.fusion.checkpoint import CheckpointError, read_checkpoint_bytes
    try:
        path = resolve_model_path(cfg.fusion_checkpoint, profile_dirs, cfg.model_dirs)
        return hashlib.sha256(read_checkpoint_bytes(path)).hexdigest()
    except (ConfigError, CheckpointError) as exc:
        raise ModelBuildError(f"fusion.checkpoint: {exc}") from None


def build_bundle(cfg: NodeConfig, profile_dirs: Sequence[Path], version: int,
                 previous: ModelBundle | None = None) -> ModelBundle:
    """Build a complete bundle; raises ModelBuildError with the reason. Physics is reused from
    `previous` when nothing it depends on changed (so the transient state carries over). The
    checkpoint is loaded (and validated) only for fusion.method=learned; otherwise only its
    sha256 is taken, for provenance."""
    if cfg.fusion_method not in FUSION_METHODS:
        raise ModelBuildError(f"unknown fusion.method {cfg.fusion_method!r}")
    if cfg.fusion_method == "learned" and not cfg.fusion_checkpoint:
        fusion_function(cfg)  # raises the reason before any model is built
    if previous is not None and previous.config.physics_key() == cfg.physics_key():
        physics, fresh = previous.physics, False
    else:
        physics, fresh = build_physics(cfg, profile_dirs, smoke_test=False), True
    defaults = resolved_defaults(cfg, physics.tyre)
    learned = None
    if cfg.fusion_method == "learned":
        learned = load_learned(cfg, profile_dirs, physics)
        ckpt = learned.sha256
    else:
        ckpt = checkpoint_sha256(cfg, profile_dirs)
    fuse = fusion_function(cfg, learned)
    if fresh:  # after the checkpoint's checks: a refused checkpoint costs no kernel compile
        _smoke_test(physics)
    _smoke_test(physics, fuse, defaults)
    info = ModelInfo(tir_name=physics.tyre.name, tir_sha256=physics.tyre.sha256,
                     use_mode=cfg.use_mode, fusion_method=cfg.fusion_method,
                     brush_mode=cfg.brush_mode, pacejka_transient=cfg.pacejka_transient,
                     checkpoint_sha256=ckpt, version=version)
    return ModelBundle(config=cfg, physics=physics, defaults=defaults, fuse=fuse,
                       frame_ids=tuple(contract.frame_id(w, cfg.frame_prefix) for w in cfg.wheels), info=info,
                       fusion_model=learned.fusion_model if learned is not None else None)
