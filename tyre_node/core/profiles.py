"""Profiles: a ROS params file (`/**: ros__parameters: ...`) read without ROS, and the physics a
profile makes, built exactly as the node builds it (for the trainer, the demo and `tyre fit`).

A profile's values are the node's parameters (`core.params`), flattened to dotted names
(`pacejka: {tir_file: X}` -> `pacejka.tir_file`); relative model paths resolve against the
profile's own folder first (`core.params.resolve_model_path`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from tyre_node.core.params import ConfigError, config_from_values

DEFAULT_PROFILE = Path("config") / "tyre_node.yaml"  # relative to the package share


def default_profile() -> Path:
    """The package's default profile (config/tyre_node.yaml of the checkout or the install)."""
    from tyre_node.resources import ResourceNotFound, package_share

    try:
        return package_share() / DEFAULT_PROFILE
    except ResourceNotFound as err:
        raise ConfigError(str(err)) from None


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def read_profile(path: Path) -> dict[str, Any]:
    """The parameter values of a ROS params YAML file (every node section's ros__parameters);
    ConfigError with the reason when the file cannot be one."""
    import yaml

    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"cannot read profile {path}: {err.strerror or err}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"profile {path} is not valid YAML: {err}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"profile {path}: expected '/**: ros__parameters: ...'")
    values: dict[str, Any] = {}
    for section in doc.values():
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            values.update(_flatten(section["ros__parameters"]))
    if not values:
        raise ConfigError(f"profile {path}: no ros__parameters section")
    return values


def node_physics(profile: Path | None, tir: Path | None = None) -> tuple[Any, Any, Any, str]:
    """(WheelModel, StateRules, TyreProperties, profile path) exactly as the node builds them: the
    profile's `defaults.*` resolved against the .tir and its `bad_input.*` limits. None: the
    default profile. `tir` replaces the profile's `pacejka.tir_file` (as `-p pacejka.tir_file:=...`
    would). ConfigError (a bad profile) or ModelBuildError (a model that cannot be built)
    with the reason."""
    from tyre_node.core.models import ModelBuildError, build_physics, resolved_defaults
    from tyre_node.fusion.dataset import StateRules

    profile = (default_profile() if profile is None else profile).expanduser().resolve()
    values = read_profile(profile)
    values["fusion.method"] = "pacejka"  # the physics only, never the profile's fusion
    if tir is not None:  # named on the command line: its folder may hold model files, as a profile's does
        tir_path = Path(tir).expanduser().resolve()
        values["pacejka.tir_file"] = str(tir_path)
        values["model_dirs"] = ":".join(d for d in (str(values.get("model_dirs") or ""), str(tir_path.parent)) if d)
    try:
        cfg = config_from_values(values)
        physics = build_physics(cfg, [profile.parent])
    except (ConfigError, ModelBuildError) as err:
        raise type(err)(f"profile {profile}: {err}") from None
    rules = StateRules(resolved_defaults(cfg, physics.tyre), cfg.limits)
    return physics.wheel_model, rules, physics.tyre, str(profile)
