"""The wheel state as a named record: the one definition of the state-channel contract.

A state (on the wire a sensor_msgs/JointState used as a named record) is a set of channels:
`name[i]` is a channel name and `position[i]` its value; channel order is free. `CHANNEL_FIELDS`
says which `WheelInput` field each channel feeds; `REQUIRED_CHANNELS` must be present, the
optional ones take `ChannelDefaults` when absent. A record that cannot be evaluated is rejected
with one reason from `DROP_REASONS`; the checks run in the order of that tuple, so a record with
several faults is counted under the first one; `InputLimits` are the "absurd" bounds.

Everyone reads states through this module: the node,
the trainer's bag replay (`tyre_node.fusion.dataset`), the CSV export and the simulator's channel
list. The channel names themselves are spelled in `tyre_node.contract`. Stdlib only (plus the
physics layer's `WheelInput`): no rclpy, no torch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from tyre_node.contract import CHANNEL_FIELDS, REQUIRED_CHANNELS
from tyre_node.physics.wheel import WheelInput

__all__ = ["CHANNEL_FIELDS", "DROP_REASONS", "FIELD_CHANNELS", "KNOWN_CHANNELS", "OPTIONAL_CHANNELS",
           "REQUIRED_CHANNELS", "ChannelDefaults", "InputLimits", "ParseResult", "StateValues",
           "parse_state"]

FIELD_CHANNELS: dict[str, str] = {f: c for c, f in CHANNEL_FIELDS.items()}
OPTIONAL_CHANNELS: tuple[str, ...] = tuple(c for c in CHANNEL_FIELDS if c not in REQUIRED_CHANNELS)
KNOWN_CHANNELS = frozenset(CHANNEL_FIELDS)
assert set(FIELD_CHANNELS) == set(WheelInput._fields), \
    "every WheelInput field is fed by one channel"  # noqa: S101 — an import-time invariant of these tables

# Order matters: it is the order of the checks (see module docstring).
DROP_REASONS: tuple[str, ...] = (
    "oversized_state",    # the message is larger than limits.max_state_bytes (checked by the node, unread)
    "too_many_channels",  # it names more than limits.max_channels (checked by the node before the names)
    "malformed_cdr",      # the bytes received are not a JointState (checked by the node)
    "length_mismatch",    # len(name) != len(position)
    "duplicate_channel",  # one channel named twice: ambiguous
    "missing_channel",    # a required channel is absent
    "non_finite",         # NaN or inf in a channel the node uses
    "negative_load",      # vertical_load < 0
    "absurd_load",        # vertical_load above limits.max_vertical_load
    "absurd_slip",        # |slip_ratio| or |slip_angle| beyond the absurd limits
    "absurd_speed",       # |longitudinal_speed| or |angular_speed| beyond the absurd limits
    "absurd_value",       # inclination, pressure, turn slip or road friction out of range
    "non_finite_output",  # the models produced NaN/inf (never published)
)


@dataclass(frozen=True, slots=True)
class InputLimits:
    """Magnitudes beyond which an input is not a tyre state but garbage (dropped, not clamped).

    Slips within these but beyond the .tir's own ranges are clamped by the Magic Formula's limit
    checks instead (and flagged)."""
    max_vertical_load: float = 1.0e5        # N
    max_abs_slip_ratio: float = 10.0        # -
    max_abs_slip_angle: float = math.pi / 2  # rad: atan(Vy/|Vx|) cannot exceed it
    max_abs_speed: float = 150.0            # m/s
    max_abs_angular_speed: float = 2000.0   # rad/s
    max_abs_inclination: float = math.pi / 4  # rad
    max_pressure: float = 2.0e6             # Pa (pressure must also be > 0)
    max_abs_turn_slip: float = 10.0         # 1/m
    min_road_friction: float = 1.0e-3       # - (a friction of ~0 makes the MF's Mz NaN)
    max_road_friction: float = 5.0          # -
    # A state has about 10 channels (a few hundred bytes): far larger ones are garbage, and are
    # refused before their names are decoded, so that they cost no other wheel a state.
    max_channels: int = 64
    max_state_bytes: int = 8192             # CDR bytes of one state message
    max_abs_reference: float = 1.0e6        # N, N·m: a larger reference force or moment is refused


@dataclass(frozen=True, slots=True)
class ChannelDefaults:
    """Values used when an optional channel is absent (already resolved against the .tir)."""
    inclination_angle: float = 0.0
    longitudinal_speed: float = 16.7
    pressure: float = 2.2e5
    turn_slip: float = 0.0
    road_friction: float = 1.0


# One wheel's operating point in SI (ISO-W): the physics layer's own input record, so the
# hot path builds it once (fields Fz, kappa, alpha, gamma, Vx, P, phit, road_friction, omega).
StateValues = WheelInput


@dataclass(frozen=True, slots=True)
class ParseResult:
    """Either `values` (accepted) or `reason` + `detail` (dropped). `unknown` lists ignored channels."""
    values: StateValues | None
    reason: str | None = None
    detail: str = ""
    unknown: tuple[str, ...] = ()


def _rejected(reason: str, detail: str, unknown: tuple[str, ...] = ()) -> ParseResult:
    return ParseResult(None, reason, detail, unknown)


@dataclass(frozen=True, slots=True)
class _Layout:
    """What a JointState's `name` list alone decides: a rejection, or where each channel is."""
    rejection: tuple[str, str] | None  # (reason, detail): duplicate_channel or missing_channel
    unknown: tuple[str, ...]
    index: tuple[int, ...]             # position index per CHANNEL_FIELDS channel, -1 if absent


_LAYOUTS: dict[tuple[str, ...], _Layout] = {}
_LAYOUTS_MAX = 64
# parse_state unpacks _Layout.index in this order
assert tuple(CHANNEL_FIELDS.values()) == ("kappa", "alpha", "Fz", "gamma", "Vx", "P", "phit",  # noqa: S101 — import-time
                                          "road_friction", "omega")


def _layout(names: Sequence[str]) -> _Layout:
    """The layout of `names` (remembered: a sender's names are the same in every message)."""
    key = names if names.__class__ is tuple else tuple(names)
    layout = _LAYOUTS.get(key)
    if layout is None:
        layout = _new_layout(key)
        if len(_LAYOUTS) < _LAYOUTS_MAX:
            _LAYOUTS[key] = layout
    return layout


def _new_layout(names: tuple[str, ...]) -> _Layout:
    where = {name: i for i, name in enumerate(names)}
    if len(where) != len(names):
        return _Layout(("duplicate_channel", "a channel is named more than once"), (), ())
    unknown = () if KNOWN_CHANNELS.issuperset(where) else \
        tuple(sorted(k for k in where if k not in KNOWN_CHANNELS))
    for channel in REQUIRED_CHANNELS:
        if channel not in where:
            return _Layout(("missing_channel", f"required channel {channel!r} is absent"), unknown, ())
    return _Layout(None, unknown, tuple(where.get(channel, -1) for channel in CHANNEL_FIELDS))


def parse_state(names: Sequence[str], positions: Sequence[float], defaults: ChannelDefaults,
                limits: InputLimits) -> ParseResult:
    """Turn a JointState's `name`/`position` into `StateValues`, or say why it cannot be used."""
    if len(names) > limits.max_channels:
        return _rejected("too_many_channels", f"{len(names)} channels > {limits.max_channels}")
    if len(names) != len(positions):
        return _rejected("length_mismatch", f"{len(names)} names but {len(positions)} positions")
    layout = _layout(names)
    unknown = layout.unknown
    if layout.rejection is not None:
        return _rejected(*layout.rejection, unknown)
    i_kappa, i_alpha, i_Fz, i_gamma, i_Vx, i_P, i_phit, i_mu, i_omega = layout.index  # CHANNEL_FIELDS order
    kappa = float(positions[i_kappa])
    alpha = float(positions[i_alpha])
    Fz = float(positions[i_Fz])
    gamma = float(positions[i_gamma] if i_gamma >= 0 else defaults.inclination_angle)
    Vx = float(positions[i_Vx] if i_Vx >= 0 else defaults.longitudinal_speed)
    P = float(positions[i_P] if i_P >= 0 else defaults.pressure)
    phit = float(positions[i_phit] if i_phit >= 0 else defaults.turn_slip)
    mu = float(positions[i_mu] if i_mu >= 0 else defaults.road_friction)
    omega = float(positions[i_omega]) if i_omega >= 0 else None
    isfinite = math.isfinite
    if not (isfinite(kappa) and isfinite(alpha) and isfinite(Fz) and isfinite(gamma) and isfinite(Vx)
            and isfinite(P) and isfinite(phit) and isfinite(mu) and (omega is None or isfinite(omega))):
        return _rejected("non_finite", "NaN or inf in a channel", unknown)
    reason = _range_fault(Fz, kappa, alpha, gamma, Vx, P, phit, mu, omega, limits)
    if reason is not None:
        return _rejected(reason[0], reason[1], unknown)
    return ParseResult(StateValues(Fz, kappa, alpha, gamma, Vx, P, phit, mu, omega), None, "", unknown)


def _range_fault(Fz: float, kappa: float, alpha: float, gamma: float, Vx: float, P: float,
                 phit: float, mu: float, omega: float | None,
                 limits: InputLimits) -> tuple[str, str] | None:
    if Fz < 0.0:
        return "negative_load", f"vertical_load {Fz:g} N < 0"
    if Fz > limits.max_vertical_load:
        return "absurd_load", f"vertical_load {Fz:g} N > {limits.max_vertical_load:g} N"
    if abs(kappa) > limits.max_abs_slip_ratio:
        return "absurd_slip", f"|slip_ratio| {abs(kappa):g} > {limits.max_abs_slip_ratio:g}"
    if abs(alpha) > limits.max_abs_slip_angle:
        return "absurd_slip", f"|slip_angle| {abs(alpha):g} rad > {limits.max_abs_slip_angle:g} rad"
    if abs(Vx) > limits.max_abs_speed:
        return "absurd_speed", f"|longitudinal_speed| {abs(Vx):g} m/s > {limits.max_abs_speed:g} m/s"
    if omega is not None and abs(omega) > limits.max_abs_angular_speed:
        return "absurd_speed", f"|angular_speed| {abs(omega):g} rad/s > {limits.max_abs_angular_speed:g}"
    if abs(gamma) > limits.max_abs_inclination:
        return "absurd_value", f"|inclination_angle| {abs(gamma):g} rad > {limits.max_abs_inclination:g}"
    if not 0.0 < P <= limits.max_pressure:
        return "absurd_value", f"pressure {P:g} Pa outside (0, {limits.max_pressure:g}]"
    if abs(phit) > limits.max_abs_turn_slip:
        return "absurd_value", f"|turn_slip| {abs(phit):g} 1/m > {limits.max_abs_turn_slip:g}"
    if not limits.min_road_friction <= mu <= limits.max_road_friction:
        return "absurd_value", (f"road_friction {mu:g} outside [{limits.min_road_friction:g}, "
                                f"{limits.max_road_friction:g}]")
    return None
