"""Bags -> paired training samples, replayed through the same physics as the node.

For each bag, every `<ns>/wheels/<w>/state` stream is decoded (JointState named record) and sorted
by header stamp; the whole stream, including states that have no reference, is replayed through
`tyre_node.physics.wheel.replay` in stamp order, so the transient (relaxation) state is carried
from message to message exactly as the node carries it. Each state is then paired with the
`<ns>/wheels/<w>/force/reference` message of the same header stamp. States without a reference
are skipped and counted; so are references without a state, states the node would drop (counted
under the node's own reason names, `DROP_REASONS`), duplicated stamps and undecodable messages.
States that carry no `road_friction` channel are replayed (they carry the transient state) but not
paired, and counted (`no_road_friction`): their features would be relative to the profile's default
friction, not the road's, and the node serves the Magic Formula for them anyway
(`inference.friction_fallback`). `keep_unknown_friction` pairs them (the suite scores them so).

The bags are read in file order and sorted by log time here (`_read_streams`), and each message
is decoded by the node's own direct CDR readers (`tyre_node.cdr`) when it is plain CDR, by the
bag reader's full decoder (mcap_ros2) otherwise: both give the same values for a plain message
(test_node_cdr.py). Measured on the same 240 k messages of a bench bag in one run (bench/bench_fit.py,
load average 5.6 on 2 cores), per message: reading 32 us in log-time order, 18 us in file order;
decoding a JointState 35 us by mcap_ros2, 22 us by rosbags, 3.5 us direct; a WrenchStamped 21, 8.5
and 2.4 us. A replay of 2 M messages is mostly this, so the standard decoders would triple it.

Each state is read by exactly the node's `tyre_node.physics.state.parse_state`, with the node's
`StateRules`: the profile's `defaults.*` (0 speed / pressure resolved to the .tir's LONGVL /
INFLPRES) and `bad_input.*` limits, so a state trains the fusion if and only if the node would
serve it.
"""
from __future__ import annotations

import contextlib
import dataclasses
import gc
import hashlib
from collections import Counter
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from tyre_node import contract
from tyre_node.bag.reader import BagReader, stamp_ns
from tyre_node.cdr import decode_joint_state, decode_wrench_stamped
from tyre_node.fusion.features import OPERATING_POINT
from tyre_node.fusion.inference import ROAD_FRICTION_CHANNEL
from tyre_node.physics.state import ChannelDefaults, InputLimits, parse_state
from tyre_node.physics.wheel import WheelInput


@dataclass(frozen=True)
class StateRules:
    """How the node reads a state: defaults of absent optional channels (already resolved against
    the .tir) and the bad-input limits. `tyre_node.core.profiles.node_physics` builds them from a profile
    exactly as the node does; the defaults here are the node's built-in ones."""
    defaults: ChannelDefaults = field(default_factory=ChannelDefaults)
    limits: InputLimits = field(default_factory=InputLimits)


@dataclass
class ReplayStats:
    """What happened to each message of the bags read. `invalid` counts the states the node would drop,
    by the node's reason (`DROP_REASONS`); `undecodable` counts references that cannot be decoded."""
    states: int = 0
    paired: int = 0
    skipped_no_reference: int = 0
    orphan_references: int = 0
    duplicate_stamps: int = 0
    undecodable: int = 0
    invalid: Counter = field(default_factory=Counter)
    streams: int = 0
    no_road_friction: int = 0      # states without the road_friction channel, not paired (module docstring)

    def add(self, other: "ReplayStats") -> None:
        for f in fields(self):  # the counts add up; `invalid`, a Counter, adds per reason
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "invalid": dict(self.invalid)}


@dataclass
class SampleSet:
    """Paired samples; row i is one wheel state with its model outputs and reference."""
    op: dict[str, np.ndarray]      # OPERATING_POINT name -> (N,)
    pacejka: np.ndarray            # (N, 6) Fx, Fy, Fz, Mx, My, Mz
    brush: np.ndarray              # (N, 6)
    relaxed: np.ndarray            # (N, 2) kappa', alpha' (the transient slip state, rad)
    reference: np.ndarray          # (N, 6)
    stamp_ns: np.ndarray           # (N,) int64
    stream: np.ndarray             # (N,) index into `streams`
    streams: list[str]             # "<bag name>:<ns>/wheels/<w>"
    bag: np.ndarray                # (N,) index into the list of bags read
    # per stream, the whole stream as it was replayed (stamps, replay inputs: states without a reference
    # too), and each row's position in it: what `relaxed_by` replays the slips again from, as the node saw them
    stream_inputs: list[tuple[np.ndarray, dict[str, Any]]]
    position: np.ndarray           # (N,) index into the row's stream_inputs

    def __len__(self) -> int:
        return len(self.stamp_ns)

    def subset(self, index: np.ndarray) -> "SampleSet":
        return SampleSet({k: v[index] for k, v in self.op.items()}, self.pacejka[index], self.brush[index],
                         self.relaxed[index], self.reference[index], self.stamp_ns[index], self.stream[index],
                         self.streams, self.bag[index], self.stream_inputs, self.position[index])

    @staticmethod
    def concat(sets: Sequence["SampleSet"]) -> "SampleSet":
        if not sets:
            raise ValueError("no samples to concatenate")
        streams: list[str] = []
        stream_inputs: list[tuple[np.ndarray, dict[str, Any]]] = []
        stream_parts = []
        for s in sets:
            stream_parts.append(s.stream + len(streams))
            streams += s.streams
            stream_inputs += s.stream_inputs
        return SampleSet({k: np.concatenate([s.op[k] for s in sets]) for k in OPERATING_POINT},
                         np.concatenate([s.pacejka for s in sets]), np.concatenate([s.brush for s in sets]),
                         np.concatenate([s.relaxed for s in sets]), np.concatenate([s.reference for s in sets]),
                         np.concatenate([s.stamp_ns for s in sets]),
                         np.concatenate(stream_parts), streams, np.concatenate([s.bag for s in sets]),
                         stream_inputs, np.concatenate([s.position for s in sets]))


def relaxed_by(samples: SampleSet, model: Any) -> np.ndarray:
    """(N, 2) the rows' relaxed slips (kappa', alpha') replayed again by `model` (e.g. at another
    relaxation scale) over their whole streams, states without a reference included: the slips the
    node carries with that model."""
    from tyre_node.physics.wheel import replay

    relaxed = np.empty((len(samples), 2))
    for s in np.unique(samples.stream):
        rows = np.flatnonzero(samples.stream == s)
        stamps, inputs = samples.stream_inputs[s]
        out = replay(model, inputs, stamps)
        at = samples.position[rows]
        relaxed[rows, 0], relaxed[rows, 1] = out.kappa_relaxed[at], out.alpha_relaxed[at]
    return relaxed


def with_fusion_slips(samples: SampleSet, fusion_model: Any) -> SampleSet:
    """`samples` with the relaxed slips the fused path sees: replayed by `fusion_model` (a learned
    fusion's `fusion_model`, its checkpoint's relaxation scale); unchanged for None (the node's own)."""
    if fusion_model is None:
        return samples
    return dataclasses.replace(samples, relaxed=relaxed_by(samples, fusion_model))


def bag_sha256(path: Path | str) -> dict[str, Any]:
    """sha256 of each .mcap file of a bag (file or folder) and one digest over all of them."""
    path = Path(path)
    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    per_file = {}
    for f in files:
        h = hashlib.sha256()
        with open(f, "rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                h.update(block)
        per_file[f.name] = h.hexdigest()
    combined = hashlib.sha256("".join(f"{n}:{d}\n" for n, d in per_file.items()).encode()).hexdigest()
    return {"path": str(path), "sha256": combined, "files": per_file}


@dataclass
class _Stream:
    # (log time, stamp ns, values) in the order read; `_in_log_order` sorts them as the node received them
    states: list[tuple[int, int, WheelInput]] = field(default_factory=list)
    references: list[tuple[int, int, tuple[float, ...]]] = field(default_factory=list)
    unknown_friction: set[int] = field(default_factory=set)   # stamps of states without road_friction


def _state_fields(reader: Any, m: Any) -> tuple[int, Any, Any] | None:
    """(stamp ns, names, positions) of a JointState message, None if it is not one. Plain CDR goes
    through the node's own decoder (`cdr.decode_joint_state`: the same values the full decoder
    gives, at a tenth of its cost), anything else through the bag reader's full decoder."""
    fast = decode_joint_state(m.data)
    if fast is not None:
        sec, nanosec, names, positions = fast
        return sec * 1_000_000_000 + nanosec, names, positions
    msg = reader.decode(m)
    if msg is None:
        return None
    return stamp_ns(msg), msg.name, msg.position


def _reference_fields(reader: Any, m: Any) -> tuple[int, tuple[float, ...]] | None:
    """(stamp ns, (Fx, Fy, Fz, Mx, My, Mz)) of a WrenchStamped message, None if it is not one (plain
    CDR through `cdr.decode_wrench_stamped`, anything else through the full decoder)."""
    fast = decode_wrench_stamped(m.data)
    if fast is not None:
        sec, nanosec, wrench = fast
        return sec * 1_000_000_000 + nanosec, wrench
    msg = reader.decode(m)
    if msg is None:
        return None
    w = msg.wrench
    return stamp_ns(msg), (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)


def _read_streams(path: Path, rules: StateRules, stats: ReplayStats) -> dict[str, _Stream]:
    """Every wheel's states and references, read in file order (`BagReader.messages(ordered=False)`,
    half the time of the time-ordered read) and then sorted by log time, stably: the same sequence as the
    time-ordered read, so the order of equal stamps and which duplicated reference wins are too."""
    reader = BagReader(path)
    streams: dict[str, _Stream] = {}
    parsed_topics = {t: contract.parse_topic(t) for t in reader.topics}
    # topic -> (is a state, its wheel's stream)
    wanted = {t: (p.leaf == contract.STATE, p.stream) for t, p in parsed_topics.items()
              if p and p.leaf in (contract.STATE, contract.REFERENCE)}
    defaults, limits = rules.defaults, rules.limits
    for m in reader.messages(topics=list(wanted), decode=False, ordered=False):
        is_state, name = wanted[m.topic]
        stream = streams.get(name)
        if stream is None:
            stream = streams[name] = _Stream()
        if is_state:
            stats.states += 1
            state = _state_fields(reader, m)
            if state is None:  # what the node counts when the CDR bytes are not a JointState
                stats.invalid["malformed_cdr"] += 1
                continue
            parsed = parse_state(state[1], state[2], defaults, limits)
            if parsed.values is None:
                stats.invalid[parsed.reason] += 1
                continue
            stream.states.append((m.log_time_ns, state[0], parsed.values))
            if ROAD_FRICTION_CHANNEL not in state[1]:
                stream.unknown_friction.add(state[0])
        else:
            reference = _reference_fields(reader, m)
            if reference is None:
                stats.undecodable += 1
                continue
            stream.references.append((m.log_time_ns, *reference))
    return {name: s for name, s in streams.items() if s.states or s.references}


def _in_log_order(items: list[tuple]) -> list[tuple]:
    """Stable sort by log time (item[0]): linear for a bag written in log-time order."""
    return sorted(items, key=lambda item: item[0])


def _references_by_stamp(stream: _Stream, stats: ReplayStats) -> dict[int, tuple[float, ...]]:
    """stamp -> wrench; a stamp logged twice counts as a duplicate and the later one wins."""
    references: dict[int, tuple[float, ...]] = {}
    for _, stamp, wrench in _in_log_order(stream.references):
        if stamp in references:
            stats.duplicate_stamps += 1
        references[stamp] = wrench
    return references


_N_RESOLVED = WheelInput._fields.index("omega")
assert _N_RESOLVED == len(WheelInput._fields) - 1  # noqa: S101 — an import-time invariant


def replay_stream(model: Any, states: list[tuple[int, WheelInput]]) -> tuple[np.ndarray, dict, dict, Any]:
    """Replay one wheel's states (any order) through the physics in stamp order.

    Returns (stamps sorted, operating-point arrays, the replay's inputs, replay output with .pacejka/.brush
    (N, 6))."""
    from tyre_node.physics.wheel import replay

    order = sorted(range(len(states)), key=lambda i: states[i][0])
    stamps = np.array([states[i][0] for i in order], dtype=np.int64)
    rows = [states[i][1] for i in order]
    # parse_state resolves every field but omega, the last one (None when the state has no angular_speed);
    # slicing the tuples into one matrix is several times faster than a column per attribute
    resolved = np.array([r[:_N_RESOLVED] for r in rows], dtype=float).reshape(len(rows), _N_RESOLVED)
    cols = {k: resolved[:, j].copy() for j, k in enumerate(WheelInput._fields[:_N_RESOLVED])}
    omega = [r.omega for r in rows]
    cols["omega"] = np.array([np.nan if w is None else w for w in omega], dtype=float)
    inputs = dict(cols)
    if any(w is None for w in omega):
        inputs["omega"] = None  # not every state carries it: the physics derives omega from kappa
    return stamps, cols, inputs, replay(model, inputs, stamps)


@contextlib.contextmanager
def _no_cyclic_gc() -> Iterator[None]:
    """The cyclic garbage collector off while a bag is replayed. Reading a bag builds a few tuples
    per message and keeps them, none in a cycle; the collector's full passes over that growing heap
    cost a quarter of the replay (measured on two bench bags, 120 k and 240 k states: 3.6 -> 2.8 s
    and 7.3 -> 5.7 s CPU). Reference counting still frees everything as usual."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def load_bag(path: Path | str, model: Any, rules: StateRules, bag_index: int = 0,
             keep_unknown_friction: bool = False) -> tuple[SampleSet | None, ReplayStats]:
    """Paired samples of one bag (None if it has none) and what happened to its messages (states
    without road_friction are not paired unless `keep_unknown_friction`, module docstring)."""
    with _no_cyclic_gc():
        return _load_bag(Path(path), model, rules, bag_index, keep_unknown_friction)


def _load_bag(path: Path, model: Any, rules: StateRules, bag_index: int,
              keep_unknown_friction: bool) -> tuple[SampleSet | None, ReplayStats]:
    stats = ReplayStats()
    parts: list[SampleSet] = []
    for name, stream in sorted(_read_streams(path, rules, stats).items()):
        references = _references_by_stamp(stream, stats)
        if not stream.states:
            stats.orphan_references += len(references)
            continue
        stats.streams += 1
        stamps, cols, inputs, out = replay_stream(model, [(stamp, values) for _, stamp, values in
                                                  _in_log_order(stream.states)])
        unique = np.ones(len(stamps), bool)
        unique[1:] = stamps[1:] != stamps[:-1]
        stats.duplicate_stamps += int((~unique).sum())
        stamp_list = stamps.tolist()
        has_ref = np.array([s in references for s in stamp_list]) & unique
        stats.skipped_no_reference += int((~has_ref & unique).sum())
        stats.orphan_references += len(set(references) - set(stamp_list))
        if stream.unknown_friction and not keep_unknown_friction:
            unknown = np.array([s in stream.unknown_friction for s in stamp_list]) & has_ref
            stats.no_road_friction += int(unknown.sum())
            has_ref &= ~unknown
        stats.paired += int(has_ref.sum())
        if not has_ref.any():
            continue
        idx = np.flatnonzero(has_ref)
        ref = np.array([references[stamp_list[i]] for i in idx], dtype=float)
        parts.append(SampleSet({k: cols[k][idx] for k in OPERATING_POINT},
                               np.asarray(out.pacejka, float)[idx], np.asarray(out.brush, float)[idx],
                               np.stack([out.kappa_relaxed, out.alpha_relaxed], axis=1)[idx], ref,
                               stamps[idx], np.zeros(len(idx), np.int64), [f"{path.name}:{name}"],
                               np.full(len(idx), bag_index, np.int64), [(stamps, inputs)], idx))
    return (SampleSet.concat(parts) if parts else None), stats


_WORKER_PHYSICS: dict[str, tuple[Any, StateRules]] = {}  # per worker process: built once per physics


def _load_in_worker(job: tuple[Callable[[], tuple[Any, StateRules]], Path, int]
                    ) -> tuple[SampleSet | None, ReplayStats, dict[str, Any]]:
    physics, path, index = job
    key = repr(physics)  # e.g. functools.partial(<function>, profile, tir): equal for equal jobs in a worker
    if key not in _WORKER_PHYSICS:
        _WORKER_PHYSICS[key] = physics()
    model, rules = _WORKER_PHYSICS[key]
    return (*load_bag(path, model, rules, index), bag_sha256(path))


def load_bags(paths: Iterable[Path | str], model: Any, rules: StateRules,
              progress: bool = False, jobs: int = 1,
              physics: Callable[[], tuple[Any, StateRules]] | None = None
              ) -> tuple[SampleSet, ReplayStats, list[dict[str, Any]]]:
    """All paired samples of several bags, the summed stats and each bag's hashes.

    jobs > 1 replays the bags in that many processes; `physics` (a picklable callable returning
    (model, rules), e.g. a functools.partial of `cli.train.node_physics`-like code) then builds the
    model in each worker, since a compiled model does not pickle. The result is the same, in order.
    (The workers hand their arrays back through the pool's pipe, between this program's own
    processes; no file or message from outside is ever unpickled.)"""
    from tqdm import tqdm

    paths = [Path(p) for p in paths]
    total = ReplayStats()
    sets, hashes = [], []
    if jobs > 1 and physics is not None and len(paths) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=min(jobs, len(paths))) as pool:
            results = list(tqdm(pool.map(_load_in_worker, [(physics, p, i) for i, p in enumerate(paths)]),
                                total=len(paths), desc="replaying bags", unit="bag", disable=not progress))
    else:
        results = [(*load_bag(p, model, rules, i), bag_sha256(p))
                   for i, p in enumerate(tqdm(paths, desc="replaying bags", unit="bag", disable=not progress))]
    for samples, stats, digest in results:
        total.add(stats)
        hashes.append({**digest, **{"paired": stats.paired}})
        if samples is not None:
            sets.append(samples)
    if not sets:
        raise ValueError(f"no state paired with a reference in {', '.join(map(str, paths))} "
                         f"(read {total.states} states, {total.orphan_references} unpaired references, "
                         f"{total.no_road_friction} states without road_friction not paired)")
    return SampleSet.concat(sets), total, hashes
