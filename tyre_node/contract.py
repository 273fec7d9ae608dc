"""The outside contract of tyre_node, spelled once: wheels, model names, topic names, message
types, frame ids and channel names.

Every layer (node, simulator, recorder, exporter, trainer, test harness, demo) builds and parses
its topic names here, so a rename is one edit and `test/test_layers.py` can check that no other
module spells a `wheels/` topic. Stdlib only; it imports nothing of tyre_node, so every layer,
physics included, may import it.

Topic names, per wheel `w` (README "Topic contract"):

    wheels/<w>/state              sensor_msgs/msg/JointState       in: the named-record state
    wheels/<w>/force/reference    geometry_msgs/msg/WrenchStamped  in, optional: the "real" force
    wheels/<w>/force/<model>      geometry_msgs/msg/WrenchStamped  out, one per model of MODELS
    wheels/<w>/force/fused_std    geometry_msgs/msg/WrenchStamped  out, learned fusion only: std of force/fused
    /diagnostics                  diagnostic_msgs/msg/DiagnosticArray

The node uses them relative (in its namespace); a client outside names the namespace. Every topic
function takes `namespace`: None gives the relative name, a string ("" for the root namespace,
"/vehicle", ...) the absolute one.
"""
from __future__ import annotations

import re
from typing import NamedTuple

# -- wheels and models -------------------------------------------------------------------------
WHEELS: tuple[str, ...] = ("fl", "fr", "rl", "rr")  # the default of the node's `wheels` parameter

PACEJKA, BRUSH, FUSED = "pacejka", "brush", "fused"
# The one order of the output models: diagnostics keys, the live RMSE rows, the CSV export's
# columns and every client's tables follow it.
MODELS: tuple[str, ...] = (PACEJKA, BRUSH, FUSED)
# wheels/<w>/force/fused_std: one standard deviation per wrench component of force/fused, same stamp
# (the learned fusion's calibrated ensemble spread; published only with fusion.method = learned)
FUSED_STD = "fused_std"
OUTPUTS: tuple[str, ...] = (*MODELS, FUSED_STD)  # every wheels/<w>/force/<output> the node publishes
REFERENCE = "reference"  # the input wrench on wheels/<w>/force/reference

# -- channels ----------------------------------------------------------------------------------
# State channels (JointState `name[i]`, value in `position[i]`), SI units, radians: name -> the
# physics.wheel.WheelInput field it feeds. Order is free on the wire.
CHANNEL_FIELDS: dict[str, str] = {
    "slip_ratio": "kappa",               # -
    "slip_angle": "alpha",               # rad
    "vertical_load": "Fz",               # N
    "inclination_angle": "gamma",        # rad
    "longitudinal_speed": "Vx",          # m/s
    "pressure": "P",                     # Pa
    "turn_slip": "phit",                 # 1/m
    "road_friction": "road_friction",    # - (scales LMUX, LMUY)
    "angular_speed": "omega",            # rad/s
}
REQUIRED_CHANNELS: tuple[str, ...] = ("slip_ratio", "slip_angle", "vertical_load")
# The six components of every WrenchStamped, in message order: force (x, y, z), torque (x, y, z).
WRENCH_CHANNELS: tuple[str, ...] = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
# The channels the estimates differ in, and that the fusion, the fit and the metrics work on: Fz, Mx and
# My are the Magic Formula's in every estimate.
FORCE_CHANNELS: tuple[str, ...] = ("Fx", "Fy", "Mz")
# how reports and tables write the units
WRENCH_UNITS: dict[str, str] = {ch: "N m" if ch.startswith("M") else "N" for ch in WRENCH_CHANNELS}
FORCE_UNITS: dict[str, str] = {ch: WRENCH_UNITS[ch] for ch in FORCE_CHANNELS}

# -- message types -----------------------------------------------------------------------------
STATE_TYPE = "sensor_msgs/msg/JointState"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
PARAMETER_EVENT_TYPE = "rcl_interfaces/msg/ParameterEvent"

# -- node-wide topics and names ----------------------------------------------------------------
NODE_NAME = "tyre_node"
DIAGNOSTICS_TOPIC = "/diagnostics"
PARAMETER_EVENTS_TOPIC = "/parameter_events"
CLOCK_TOPIC = "/clock"
DEFAULT_FRAME_PREFIX = "wheel_"  # the default of the node's `frame_prefix` parameter
PROVENANCE_RECORD = "tyre_node"  # the MCAP metadata record that holds a recording's provenance


def wheel_stream(wheel: str, namespace: str | None = None) -> str:
    """`wheels/<w>` (relative) or `<namespace>/wheels/<w>`: the prefix of all the wheel's topics."""
    base = f"wheels/{wheel}"
    return base if namespace is None else f"{namespace.rstrip('/')}/{base}"


def state_topic(wheel: str, namespace: str | None = None) -> str:
    """`wheels/<w>/state` (relative), or `<namespace>/wheels/<w>/state`."""
    return f"{wheel_stream(wheel, namespace)}/state"


def force_topic(wheel: str, model: str, namespace: str | None = None) -> str:
    """`wheels/<w>/force/<model>` for an output model or REFERENCE."""
    return f"{wheel_stream(wheel, namespace)}/force/{model}"


def reference_topic(wheel: str, namespace: str | None = None) -> str:
    """`wheels/<w>/force/reference`: the optional reference force of the wheel's states."""
    return force_topic(wheel, REFERENCE, namespace)


def frame_id(wheel: str, prefix: str = DEFAULT_FRAME_PREFIX) -> str:
    """header.frame_id of a wheel's outputs (and of the simulator's states and references)."""
    return prefix + wheel


def rmse_key(model: str, channel: str) -> str:
    """The /diagnostics key of a wheel's live RMSE of `model` in `channel` (WRENCH_CHANNELS)."""
    return f"rmse.{model}.{channel}"


class WheelTopic(NamedTuple):
    """A parsed wheel topic: `leaf` is "state", or the model of a force topic (REFERENCE too)."""
    namespace: str   # "" for the root namespace, else "/vehicle" etc.
    wheel: str
    leaf: str

    @property
    def stream(self) -> str:
        """`<namespace>/wheels/<w>`: the wheel's stream, shared by its state and force topics."""
        return wheel_stream(self.wheel, self.namespace)


STATE = "state"
_WHEEL_TOPIC = re.compile(r"^(?P<ns>.*)/wheels/(?P<wheel>[^/]+)/(?:(?P<state>state)|force/(?P<model>[^/]+))$")


def parse_topic(topic: str) -> WheelTopic | None:
    """The namespace, wheel and leaf of an absolute wheel topic (as recorded in a bag), or None."""
    match = _WHEEL_TOPIC.match(topic)
    if match is None:
        return None
    return WheelTopic(match["ns"], match["wheel"], STATE if match["state"] else match["model"])


# The topics of one wheel `<w>` and the node-wide ones: (topic, type, direction, content), for
# help texts and docs.
TOPICS: tuple[tuple[str, str, str, str], ...] = (
    (state_topic("<w>"), STATE_TYPE, "in", "the state: name[i] a channel, position[i] its value"),
    (reference_topic("<w>"), WRENCH_TYPE, "in", "optional reference force; pairs by stamp (live RMSE)"),
    (force_topic("<w>", "|".join(MODELS)), WRENCH_TYPE, "out", "the models' forces, the state's stamp"),
    (force_topic("<w>", FUSED_STD), WRENCH_TYPE, "out", "learned fusion only: one std per component of fused"),
    (DIAGNOSTICS_TOPIC, DIAGNOSTICS_TYPE, "out", "per wheel rate, drops, live RMSE; recorder"),
)


def topic_table(indent: str = "  ") -> str:
    """TOPICS as aligned plain-text lines (for `--help`)."""
    widths = [max(len(row[i]) for row in TOPICS) for i in range(3)]
    return "\n".join(indent + "  ".join(cell.ljust(w) for cell, w in zip(row[:3], widths, strict=True)) + "  " + row[3]
                     for row in TOPICS)
