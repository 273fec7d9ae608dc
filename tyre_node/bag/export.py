"""The per-wheel-sample table of a bag: each state paired with its forces by header.stamp.

Topics follow the node's contract: `<ns>/wheels/<w>/state` (sensor_msgs/JointState used as a named
record, `name[i]` -> `position[i]`) and `<ns>/wheels/<w>/force/<model>` (geometry_msgs/WrenchStamped,
same stamp as the state it belongs to). One row per state message, in log-time order; a force that
never arrives leaves its cells empty. SI units, angles in radians.
"""
from __future__ import annotations

import collections
import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

from tyre_node import contract
from tyre_node.bag.reader import BagReader, stamp_ns
from tyre_node.physics.state import FIELD_CHANNELS

MODELS = (*contract.MODELS, contract.REFERENCE)  # the force columns' models, in column order
# CSV column (named like the WheelInput field) -> state channel
STATE_COLUMNS = {column: FIELD_CHANNELS[column] for column in ("kappa", "alpha", "gamma", "Fz", "Vx")}
FORCE_COLUMNS = tuple(f"{c}_{m}" for m in MODELS for c in contract.FORCE_CHANNELS)
COLUMNS = ("stamp", "wheel", *STATE_COLUMNS, *FORCE_COLUMNS)
# A force arriving this long (log time) after its state is no longer waited for.
PAIRING_WINDOW_NS = 5_000_000_000
_MAX_UNPAIRED = 100_000


@dataclass
class WheelSample:
    """One state of one wheel and the forces published for it."""

    wheel: str
    stamp_ns: int
    log_time_ns: int
    channels: dict[str, float]
    forces: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # model -> (Fx, Fy, Mz)

    def row(self) -> dict[str, str]:
        out = {"stamp": _format_stamp(self.stamp_ns), "wheel": self.wheel}
        for column, channel in STATE_COLUMNS.items():
            out[column] = _fmt(self.channels.get(channel))
        for model in MODELS:
            fx, fy, mz = self.forces.get(model, (None, None, None))
            out[f"Fx_{model}"], out[f"Fy_{model}"], out[f"Mz_{model}"] = _fmt(fx), _fmt(fy), _fmt(mz)
        return out


def _format_stamp(stamp_ns: int) -> str:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return f"{sec}.{nsec:09d}"


def _fmt(value: float | None) -> str:
    return "" if value is None or not math.isfinite(value) else repr(float(value))


def wheel_topics(reader: BagReader) -> dict[str, tuple[str, str, str | None]]:
    """topic -> (namespace, wheel, model or None for the state topic) of the contract topics."""
    out = {}
    for name in reader.topics:
        topic = contract.parse_topic(name)
        if topic is not None and (topic.leaf == contract.STATE or topic.leaf in MODELS):
            out[name] = (topic.namespace, topic.wheel, None if topic.leaf == contract.STATE else topic.leaf)
    return out


def iter_wheel_samples(reader: BagReader) -> Iterator[WheelSample]:
    """Wheel samples in log-time order of their state messages."""
    topics = wheel_topics(reader)
    namespaces = {ns for ns, _, _ in topics.values()}

    def label(ns: str, wheel: str) -> str:
        return wheel if len(namespaces) <= 1 else contract.wheel_stream(wheel, ns)

    pending: collections.OrderedDict[tuple[str, int], WheelSample] = collections.OrderedDict()
    early_forces: dict[tuple[str, int], dict[str, tuple[float, float, float]]] = {}
    for message in reader.messages(topics=list(topics)):
        if message.msg is None:
            continue
        ns, wheel, model = topics[message.topic]
        key = (label(ns, wheel), stamp_ns(message.msg))
        if model is None:
            names, values = list(message.msg.name), list(message.msg.position)
            sample = WheelSample(key[0], key[1], message.log_time_ns,
                                 dict(zip(names, map(float, values), strict=True)) if len(names) == len(values) else {})
            sample.forces.update(early_forces.pop(key, {}))
            pending[key] = sample
        else:
            wrench = message.msg.wrench
            force = (float(wrench.force.x), float(wrench.force.y), float(wrench.torque.z))
            if key in pending:
                pending[key].forces[model] = force
            else:  # e.g. a reference recorded before its state
                early_forces.setdefault(key, {})[model] = force
                if len(early_forces) > _MAX_UNPAIRED:  # forces whose state never comes: forget the oldest
                    del early_forces[next(iter(early_forces))]
        while pending:
            oldest = next(iter(pending.values()))
            if message.log_time_ns - oldest.log_time_ns < PAIRING_WINDOW_NS:
                break
            yield pending.popitem(last=False)[1]
    yield from pending.values()


def export_csv(reader: BagReader, output: Path, progress: Callable[[int], None] | None = None) -> int:
    """Write the table; returns the number of rows."""
    rows = 0
    with open(output, "w", newline="", encoding="utf-8") as out:
        writer = csv.DictWriter(out, fieldnames=COLUMNS)
        writer.writeheader()
        for sample in iter_wheel_samples(reader):
            writer.writerow(sample.row())
            rows += 1
            if progress is not None:
                progress(1)
    return rows
