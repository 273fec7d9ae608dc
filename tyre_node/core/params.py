"""The node's parameters: one table of names, defaults, ranges and descriptions; validation into
an immutable `NodeConfig`; and profile path resolution.

Parameter names are fixed by issue 3 (outside checks use them). Float parameters must be given
as floats in YAML (`1.0`, not `1`): ROS parameters are strictly typed.

Model files (`pacejka.tir_file`, `fusion.checkpoint`) come only from these folders, in this
search order for a relative path: the folder of each `--params-file` given (last first), the
folders of the read-only `model_dirs` parameter (set at start, ':'-separated), the package's
config folder (the source tree's `config/` in a checkout, `share/tyre_node/config/` when
installed), then the package share itself (so `config/tyres/...` works too). An absolute path
must lie inside one of them; a relative one may not climb out (`..`). `record.dir` is a place to
write, so it is relative to the working directory instead.

The built-in defaults are those of the default profile, `config/tyre_node.yaml`: a node
started with no params file serves the shipped learned checkpoint and records into `bags/`.
"""
from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from tyre_node import contract
from tyre_node.physics.state import ChannelDefaults, InputLimits
from tyre_node.physics.transient import RELAXATIONS

# what force/fused carries: a fusion of the two models, or one of them as it is
FUSION_METHODS: tuple[str, ...] = ("learned", "linear", "sigmoid", contract.PACEJKA, contract.BRUSH)
BRUSH_MODES: tuple[str, ...] = ("derived", "explicit")
COMPRESSIONS: tuple[str, ...] = ("zstd", "lz4", "none")
MAX_F = 1.0e308  # "no upper bound" for float ranges


class ConfigError(ValueError):
    """A parameter set that cannot become a working node; the message is the user-facing reason."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One declared parameter. `low`/`high` become a ROS range descriptor; `choices` are checked here."""
    name: str
    default: Any
    description: str
    low: float | int | None = None
    high: float | int | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False


_LIM = InputLimits()

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("wheels", list(contract.WHEELS), f"wheel names; topics are {contract.wheel_stream('<w>')}/...",
              read_only=True),
    ParamSpec("frame_prefix", contract.DEFAULT_FRAME_PREFIX, "output header.frame_id = frame_prefix + wheel name"),
    ParamSpec("model_dirs", "", "more folders model files (.tir, checkpoints) may come from, separated by ':', "
              "besides the profile's folder and the package share (read-only: set at start)", read_only=True),
    ParamSpec("qos.depth", 100, "history depth of every subscription and publisher (reliable QoS)",
              1, 100000, read_only=True),
    ParamSpec("diagnostics.period", 1.0, "seconds between /diagnostics messages", 0.05, 3600.0,
              read_only=True),
    ParamSpec("diagnostics.rmse_window", 1000,
              "number of latest state/reference pairs per wheel in the live RMSE", 1, 1000000),
    ParamSpec("diagnostics.log_throttle", 5.0, "seconds between repeated bad-input log lines",
              0.0, 3600.0),
    # models
    ParamSpec("pacejka.tir_file", "tyres/PacejkaBook_Defaults.tir",
              "TNO .tir property file (relative: profile folder, then the package's config/)"),
    ParamSpec("pacejka.use_mode", 111, "MFeval useMode digits: limit checks 1 on / 2 off, alpha* 1 off / 2 on, "
              "1 combined slip / 2 plus turn slip", 111, 222),
    ParamSpec("pacejka.transient", False,
              "evaluate the Magic Formula on the relaxed (transient) slips instead of the inputs"),
    ParamSpec("transient.max_gap", 0.1,
              "seconds: a larger stamp gap (or a jump back) restarts the transient slip state",
              1e-6, 3600.0),
    ParamSpec("transient.relaxation", "nonlinear",
              "slip relaxation: linear (sigma = K/C of the .tir, the newest sample held) or nonlinear (chord "
              "relaxation length, sigma_kappa faded out below 5 m/s, inputs ramped between samples; "
              "physics/wheel.py). A learned checkpoint needs the one it was trained with", choices=RELAXATIONS),
    ParamSpec("brush.mode", "derived",
              "derived: brush twin of the Magic Formula at each load; explicit: brush.cpx..mu_y "
              "(magnitudes; stiffness signs follow the .tir)",
              choices=BRUSH_MODES),
    ParamSpec("brush.cpx", 0.0, "explicit mode: longitudinal tread stiffness per unit length, N/m^2",
              0.0, MAX_F),
    ParamSpec("brush.cpy", 0.0, "explicit mode: lateral tread stiffness per unit length, N/m^2",
              0.0, MAX_F),
    ParamSpec("brush.a", 0.0, "explicit mode: contact patch half length, m", 0.0, 10.0),
    ParamSpec("brush.mu_x", 0.0, "explicit mode: longitudinal friction coefficient", 0.0, 10.0),
    ParamSpec("brush.mu_y", 0.0, "explicit mode: lateral friction coefficient", 0.0, 10.0),
    ParamSpec("fusion.method", "learned", "what force/fused carries: " + "|".join(FUSION_METHODS),
              choices=FUSION_METHODS),
    ParamSpec("fusion.checkpoint", "fusion/default.safetensors",
              "learned fusion checkpoint (safetensors + JSON metadata; relative: profile folder, "
              "then the package's config/)"),
    ParamSpec("fusion.publish_std", True,
              "learned fusion: also publish force/fused_std, the fused force's standard deviation "
              "(one more message per state; off saves its DDS cost)"),
    ParamSpec("fusion.linear.w", 0.5, "linear blend weight of the Magic Formula force", 0.0, 1.0),
    ParamSpec("fusion.sigmoid.s", 10.0, "sigmoid blend steepness (per newton)", -1.0e6, 1.0e6),
    ParamSpec("fusion.sigmoid.c", 0.5, "sigmoid blend centre (newtons)", -1.0e9, 1.0e9),
    # defaults of the optional state channels
    ParamSpec("defaults.inclination_angle", 0.0, "rad, when the state has no inclination_angle",
              -math.pi / 4, math.pi / 4),
    ParamSpec("defaults.longitudinal_speed", 0.0,
              "m/s when the state has no longitudinal_speed; 0 = the .tir's LONGVL", -150.0, 150.0),
    ParamSpec("defaults.pressure", 0.0,
              "Pa when the state has no pressure; 0 = the .tir's INFLPRES (NOMPRES if absent)",
              0.0, 2.0e6),
    ParamSpec("defaults.turn_slip", 0.0, "1/m, when the state has no turn_slip", -10.0, 10.0),
    ParamSpec("defaults.road_friction", 1.0,
              "road friction scale (multiplies LMUX, LMUY) when the state has no road_friction",
              1e-3, 5.0),
    # bad-input limits (beyond these an input is dropped; the .tir's ranges clamp, not drop)
    ParamSpec("bad_input.max_vertical_load", _LIM.max_vertical_load, "N", 1.0, MAX_F),
    ParamSpec("bad_input.max_abs_slip_ratio", _LIM.max_abs_slip_ratio, "-", 1e-3, MAX_F),
    ParamSpec("bad_input.max_abs_slip_angle", _LIM.max_abs_slip_angle, "rad", 1e-3, math.pi / 2),
    ParamSpec("bad_input.max_abs_speed", _LIM.max_abs_speed, "m/s", 1e-3, MAX_F),
    ParamSpec("bad_input.max_abs_angular_speed", _LIM.max_abs_angular_speed, "rad/s", 1e-3, MAX_F),
    ParamSpec("bad_input.min_road_friction", _LIM.min_road_friction,
              "smallest road_friction accepted (-); below it the Magic Formula degenerates",
              1e-6, 1.0),
    ParamSpec("bad_input.max_channels", _LIM.max_channels,
              "a state naming more channels is dropped before its names are decoded (a state has ~10)",
              1, 100000),
    ParamSpec("bad_input.max_state_bytes", _LIM.max_state_bytes,
              "bytes: a larger state message is dropped unread (and not recorded)", 64, 1 << 26),
    ParamSpec("bad_input.max_abs_reference", _LIM.max_abs_reference,
              "N and N·m: a reference force or moment beyond it is refused (kept out of the live RMSE)",
              1.0, MAX_F),
    # recording (issue 4)
    ParamSpec("record.enabled", True, "record inputs, outputs, /diagnostics, parameter events"),
    ParamSpec("record.dir", "bags", "folder for recordings (relative: the working directory); one that "
              "cannot be written is refused"),
    ParamSpec("record.max_bytes", 512 * 1024 * 1024, "rotate a file above this size", 1024, 2**62),
    ParamSpec("record.max_duration", 3600.0, "rotate a file after this many seconds", 0.1, 1.0e9),
    ParamSpec("record.flush_period", 0.5, "seconds between chunk flushes to disk", 0.01, 60.0),
    ParamSpec("record.queue_size", 100000, "messages buffered before the recorder drops", 1, 10**8),
    ParamSpec("record.compression", "zstd", "|".join(COMPRESSIONS), choices=COMPRESSIONS),
)
SPECS: dict[str, ParamSpec] = {p.name: p for p in PARAMETERS}


@dataclass(frozen=True, slots=True)
class RecordSettings:
    """The record.* parameters, named like them."""
    enabled: bool
    dir: str
    max_bytes: int
    max_duration: float
    flush_period: float
    queue_size: int
    compression: str


@dataclass(frozen=True, slots=True)
class NodeConfig:
    """Every parameter value, validated. `values` keeps the raw name -> value map (for provenance)."""
    wheels: tuple[str, ...]
    frame_prefix: str
    model_dirs: tuple[str, ...]
    tir_file: str
    use_mode: int
    pacejka_transient: bool
    transient_max_gap: float
    transient_relaxation: str
    brush_mode: str
    brush_explicit: tuple[float, ...]  # cpx, cpy, a, mu_x, mu_y
    fusion_method: str
    fusion_checkpoint: str
    publish_std: bool
    linear_w: float
    sigmoid_s: float
    sigmoid_c: float
    defaults_raw: ChannelDefaults   # 0 speed / 0 pressure still mean "take the .tir's"
    limits: InputLimits
    record: RecordSettings
    qos_depth: int
    diagnostics_period: float
    rmse_window: int
    log_throttle: float
    values: Mapping[str, Any] = field(repr=False, compare=False, default_factory=dict)

    def physics_key(self) -> tuple:
        """What the tyre models depend on: equal keys -> the same models can be reused."""
        return (self.tir_file, self.use_mode, self.pacejka_transient, self.transient_max_gap,
                self.transient_relaxation, self.brush_mode,
                self.brush_explicit if self.brush_mode == "explicit" else None)


def default_values() -> dict[str, Any]:
    return {p.name: p.default for p in PARAMETERS}


def _check_range(name: str, value: Any) -> None:
    spec = SPECS[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{name} must be finite, got {value}")
    if spec.low is not None and value < spec.low or spec.high is not None and value > spec.high:
        raise ConfigError(f"{name}={value} is outside [{spec.low}, {spec.high}]")


def config_from_values(values: Mapping[str, Any]) -> NodeConfig:
    """Validate a complete name -> value map (declared parameters) into a `NodeConfig`."""
    v = dict(default_values())
    v.update(values)
    for name, value in v.items():
        if name not in SPECS:
            continue
        spec = SPECS[name]
        _check_type(name, spec.default, value)
        _check_range(name, value)
        if spec.choices and value not in spec.choices:
            raise ConfigError(f"{name}={value!r} is not one of {', '.join(spec.choices)}")
    wheels = tuple(v["wheels"])
    _check_wheels(wheels)
    for name in ("frame_prefix", "pacejka.tir_file", "fusion.checkpoint", "record.dir", "model_dirs"):
        _check_text(name, v[name])
    if not v["record.dir"]:
        raise ConfigError("record.dir is empty (give a folder; record.enabled:=false stops recording)")
    brush = (v["brush.cpx"], v["brush.cpy"], v["brush.a"], v["brush.mu_x"], v["brush.mu_y"])
    if v["brush.mode"] == "explicit" and min(brush) <= 0.0:
        raise ConfigError("brush.mode=explicit needs brush.cpx, brush.cpy, brush.a, brush.mu_x and "
                          f"brush.mu_y all > 0 (got {brush})")
    if v["defaults.road_friction"] < v["bad_input.min_road_friction"]:
        raise ConfigError(f"defaults.road_friction={v['defaults.road_friction']} is below "
                          f"bad_input.min_road_friction={v['bad_input.min_road_friction']}")
    if not v["pacejka.tir_file"]:
        raise ConfigError("pacejka.tir_file is empty")
    return NodeConfig(
        wheels=wheels, frame_prefix=v["frame_prefix"], model_dirs=_model_dirs(v["model_dirs"]),
        tir_file=v["pacejka.tir_file"],
        use_mode=int(v["pacejka.use_mode"]), pacejka_transient=bool(v["pacejka.transient"]),
        transient_max_gap=float(v["transient.max_gap"]), transient_relaxation=str(v["transient.relaxation"]),
        brush_mode=v["brush.mode"],
        brush_explicit=tuple(float(b) for b in brush), fusion_method=v["fusion.method"],
        fusion_checkpoint=v["fusion.checkpoint"], publish_std=bool(v["fusion.publish_std"]),
        linear_w=float(v["fusion.linear.w"]),
        sigmoid_s=float(v["fusion.sigmoid.s"]), sigmoid_c=float(v["fusion.sigmoid.c"]),
        defaults_raw=ChannelDefaults(**_record_fields(v, "defaults.")),
        limits=InputLimits(**_record_fields(v, "bad_input.")),
        record=RecordSettings(**_record_fields(v, "record.")),
        qos_depth=int(v["qos.depth"]), diagnostics_period=float(v["diagnostics.period"]),
        rmse_window=int(v["diagnostics.rmse_window"]),
        log_throttle=float(v["diagnostics.log_throttle"]),
        values={k: (list(x) if isinstance(x, (list, tuple)) else x) for k, x in v.items()})


def _record_fields(values: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """The `prefix`.* parameters as keyword arguments of the record they set, each named like its
    field (`defaults.*`: ChannelDefaults, `bad_input.*`: InputLimits, `record.*`: RecordSettings),
    as the parameter's type."""
    return {name[len(prefix):]: type(spec.default)(values[name])
            for name, spec in SPECS.items() if name.startswith(prefix)}


def _check_type(name: str, default: Any, value: Any) -> None:
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, float)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    else:
        ok = isinstance(value, (list, tuple)) and all(isinstance(x, str) for x in value)
    if not ok:
        raise ConfigError(f"{name} must be of type {type(default).__name__} "
                          f"(write floats with a decimal point), got {value!r}")


MAX_TEXT_CHARS = 4096  # a path or prefix longer than PATH_MAX is garbage


def _check_text(name: str, value: str) -> None:
    """A text parameter that becomes a file name or a frame_id: no NUL, valid UTF-8, bounded."""
    if "\0" in value:
        raise ConfigError(f"{name} contains a NUL character")
    if len(value) > MAX_TEXT_CHARS:
        raise ConfigError(f"{name} is {len(value)} characters long, more than {MAX_TEXT_CHARS}")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise ConfigError(f"{name} is not valid UTF-8 text") from None


def _model_dirs(text: str) -> tuple[str, ...]:
    return tuple(part for part in text.split(":") if part)


def _check_wheels(wheels: Sequence[str]) -> None:
    if not wheels:
        raise ConfigError("wheels is empty")
    if len(set(wheels)) != len(wheels):
        raise ConfigError(f"wheels has duplicates: {list(wheels)}")
    for w in wheels:
        if not w or not all(c.isalnum() or c == "_" for c in w) or w[0].isdigit():
            raise ConfigError(f"wheel name {w!r} is not a valid ROS name token (letters, digits, _)")


def params_files_from_ros_args(ros_args: Sequence[str]) -> list[Path]:
    """The `--params-file FILE` arguments, in the order given."""
    files: list[Path] = []
    args = list(ros_args)
    for i, tok in enumerate(args):
        if tok == "--params-file" and i + 1 < len(args):
            files.append(Path(args[i + 1]).expanduser().resolve())
    return files


def model_folders(profile_dirs: Sequence[Path], model_dirs: Sequence[str] = ()) -> list[Path]:
    """The folders model files may come from, in search order: each profile's folder (last given
    first), the `model_dirs` folders, the package's config/, then the package share itself."""
    from tyre_node.resources import ResourceNotFound, package_share

    folders = [Path(p) for p in reversed(list(profile_dirs))] + [Path(d) for d in model_dirs]
    with contextlib.suppress(ResourceNotFound):
        share = package_share()
        folders += [share / "config", share]
    return [Path(os.path.abspath(f)) for f in folders]


def resolve_model_path(value: str, profile_dirs: Sequence[Path], model_dirs: Sequence[str] = ()) -> Path:
    """The model file a parameter names, only from the folders of `model_folders`: an absolute path
    must lie inside one of them, a relative one is looked for in each, in order, and may not climb
    out of it (`..`). Anything else raises ConfigError, which names the path and what is wrong and
    never the file's content. The working directory is never searched: a node behaves the same
    wherever it is started. Only names are checked here (stat, never open: a FIFO cannot block);
    the file itself is read with `tyre_node.files`."""
    folders = model_folders(profile_dirs, model_dirs)
    if not value or "\0" in value:
        raise ConfigError(f"{value!r}: not a file name")
    path = Path(value)
    candidates = [path] if path.is_absolute() else [folder / path for folder in folders]
    for candidate in candidates:
        normal = Path(os.path.normpath(candidate))
        if not any(normal.is_relative_to(folder) for folder in folders):
            continue
        if os.path.exists(normal):  # a stat, which never blocks, even on a FIFO
            return normal  # what kind of file it is, the reader checks on the open descriptor
    where = "; ".join(str(f) for f in folders)
    if path.is_absolute() and not any(Path(os.path.normpath(path)).is_relative_to(f) for f in folders):
        raise ConfigError(f"{value}: outside the folders model files may come from ({where}); "
                          "add its folder to the read-only parameter model_dirs at start")
    if not path.is_absolute() and ".." in path.parts:
        raise ConfigError(f"{value}: a relative model path may not climb out of its folder (looked in: {where})")
    raise ConfigError(f"{value}: not found (looked in: {where})")
