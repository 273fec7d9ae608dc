"""Fuzz a running tyre node with random and malformed wheel states over real DDS (loopback).

Two kinds of input, mixed at random over the 4 wheels (numpy RNG, seeded, so a run repeats):
- named records (sensor_msgs/JointState): valid states, and every documented fault -- missing or
  duplicate channels, names/values of different lengths, NaN / inf, negative or absurd loads,
  absurd slips, speeds and values, unknown / empty / long / non-ASCII channel names, ever new
  unknown names, empty messages, hundreds of channels (above `bad_input.max_channels`) and
  thousands (above `bad_input.max_state_bytes`);
- raw CDR published as bytes on the state topics: random bytes, truncated and bit-flipped
  serializations of valid states, impossible sequence lengths, and required channel names with
  an embedded NUL and more bytes after it (`slip_ratio\\0junk`).

The node subscribes raw, so every message published reaches its callback and is counted as an
input. The prediction for every message comes from the node's documented rules (`predict`): too
big (bytes, channel count), then not a JointState (`malformed_cdr`, on the payload zero-padded to
a multiple of 4 bytes, as DDS delivers it), then `tyre_node.physics.state.parse_state` with the
node's default limits. The node
runs in its own process. The run fails unless: the node is alive at the end, it counted exactly
the messages sent, its drop counters per reason equal the prediction exactly (only
`non_finite_output`, decided by the physics, is not predicted), it published exactly one fused /
pacejka / brush output per accepted state that is not `non_finite_output`, and every output value
is finite.

Known rmw_fastrtps defect (ROS 2 Jazzy, rmw_fastrtps_cpp, reproduced with two plain rclpy
processes, typed or raw subscription): publishing a 0-byte payload (`publisher.publish(b"")`) on a
reliable KEEP_LAST topic stalls that publisher's stream to the subscriber for good -- the empty
sample and every later sample of that publisher never reach it (none within 12 s, four times Fast
DDS's 3 s heartbeat period; a 1- or 5-byte payload does not do this). It lies below the node:
the node cannot see, count or prevent it, and only the faulty publisher's own stream is affected
(the other wheels' publishers keep flowing). It is what lost 632 of 3000 states with seed 1 (the
first loss on each stalled wheel was a 0-byte truncation). The fuzz stream therefore sends one NUL
byte where it draws a 0-byte payload (counted in the report), and after the judged run a probe
publishes one 0-byte payload and 50 valid states on wheel fl and reports whether the stall is still
there ("KNOWN rmw_fastrtps DEFECT reproduced"), without failing the run.

Then, against a recording node of its own, every declared parameter is set to values of every
ROS parameter type and of awkward shapes, model paths included that lead to special files (a FIFO,
/dev/zero, a folder, a file whose content is a secret, a file outside the model folders); the run
fails if one ends the node, leaves a call unanswered, or gets a refusal that quotes a file
(`fuzz_parameters`, also run by test/test_node_parameters.py).

    python tools/fuzz_node.py --messages 100000        # `make fuzz`
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

REPO = Path(__file__).resolve().parents[1]
for p in (str(REPO), str(REPO / "tools")):
    if p not in sys.path:
        sys.path.insert(0, p)

# after the sys.path set-up above: run as a script, the checkout's tyre_node comes first
from tyre_node import contract  # noqa: E402 — after the sys.path set-up
from tyre_node.contract import MODELS, WHEELS  # noqa: E402 — after the sys.path set-up
from tyre_node.contract import REQUIRED_CHANNELS as REQUIRED  # noqa: E402 — after the sys.path set-up

OPTIONAL = tuple(c for c in contract.CHANNEL_FIELDS if c not in REQUIRED)
MAX_LAG = 600  # states per wheel the node may be behind (its subscription depth is 1000)
_SPECIAL = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e308, -1e308, 5e-324, 1e6, -1e6, 1e-12])


@dataclass
class FuzzResult:
    sent: int = 0
    raw_sent: int = 0
    malformed_cdr: int = 0
    predicted: Counter = field(default_factory=Counter)  # reason -> count ("accepted" for valid)
    node_drops: Counter = field(default_factory=Counter)
    node_inputs: int = 0
    outputs: Counter = field(default_factory=Counter)
    non_finite_outputs: int = 0
    node_alive: bool = True
    lost: int = 0  # messages sent that the node never counted (lost below its callback)
    empty_replaced: int = 0  # 0-byte payloads drawn, sent as one NUL byte instead
    empty_probe: tuple[int, int] | None = None  # (valid states sent after a 0-byte payload, node counted)
    seconds: float = 0.0
    failures: list[str] = field(default_factory=list)
    parameters: "ParameterProbe | None" = None


def _value(rng: np.random.Generator, name: str) -> float:
    """A value for a channel: mostly plausible, sometimes absurd or special."""
    r = rng.random()
    if r < 0.08:
        return float(_SPECIAL[rng.integers(len(_SPECIAL))])
    if r < 0.14:
        return float(rng.normal(0.0, 1e4))
    ranges = {"slip_ratio": (-0.5, 0.5), "slip_angle": (-0.3, 0.3), "vertical_load": (-200.0, 9000.0),
              "inclination_angle": (-0.1, 0.1), "longitudinal_speed": (-5.0, 60.0), "pressure": (1e5, 3e5),
              "turn_slip": (-0.2, 0.2), "road_friction": (0.0, 1.5), "angular_speed": (-200.0, 200.0)}
    lo, hi = ranges.get(name, (-1e3, 1e3))
    return float(rng.uniform(lo, hi))


def random_record(rng: np.random.Generator) -> tuple[list[str], list[float]]:
    """A named record: a valid state or one (or several) of the documented faults."""
    kind = rng.random()
    names = list(REQUIRED) + [c for c in OPTIONAL if rng.random() < 0.4]
    if kind < 0.10 and names:
        names.remove(names[int(rng.integers(len(names)))])                     # missing channel (maybe)
    elif kind < 0.15:
        names.append(names[int(rng.integers(len(names)))])                      # duplicate channel
    elif kind < 0.22:
        names += [rng.choice(["tread_temp", "", "slip ratio", "SLIP_RATIO", "ünïcødé", "x" * 300])
                  for _ in range(int(rng.integers(1, 4)))]                         # unknown channels
    elif kind < 0.24:
        names = []                                                                 # empty message
    elif kind < 0.25:
        names += [f"extra_{k}" for k in range(int(rng.integers(100, 400)))]      # too many channels
    elif kind < 0.255:
        names += [f"x{k}" for k in range(int(rng.integers(2000, 20000)))]        # oversized state
    elif kind < 0.285:                                                             # ever new unknown names
        names += [f"u{int(rng.integers(1 << 62)):x}" for _ in range(int(rng.integers(10, 50)))]
    order = rng.permutation(len(names))
    names = [str(names[k]) for k in order]
    values = [_value(rng, n) for n in names]
    if rng.random() < 0.06:                                                        # length mismatch
        values = values[:-1] if values and rng.random() < 0.5 else values + [0.0]
    return names, values


def predict(data: bytes, defaults, limits) -> str:
    """The drop reason (or "accepted") of the state bytes `data` by the node's documented rules:
    size and channel count first, unread (`screen_joint_state`), then not a JointState
    (`malformed_cdr`: the node's reader, which test_node_cdr holds to rclpy's typesupport and whose
    names are the bytes received), then `parse_state`. DDS zero-pads every payload to a multiple
    of 4 bytes, so the prediction reads the padded bytes, as the node does."""
    from tyre_node.cdr import screen_joint_state
    from tyre_node.physics.state import parse_state
    from tyre_node.ros.node import read_joint_state

    padded = data + b"\0" * (-len(data) % 4)
    screened = screen_joint_state(padded, limits.max_state_bytes, limits.max_channels)
    if screened is not None:
        return screened[0]
    try:
        _, _, names, values = read_joint_state(padded)
    except Exception:  # noqa: BLE001 - any exception: the node catches them all the same way
        return "malformed_cdr"
    return parse_state(names, values, defaults, limits).reason or "accepted"


def _nul_named(rng: np.random.Generator) -> bytes:
    """A state whose required channel name has a NUL and more bytes after it (`slip_ratio\\0junk`):
    rclpy reads it as the channel, the node must not."""
    from tyre_node.cdr import joint_state_packer

    names = list(REQUIRED)
    which = int(rng.integers(len(names)))
    tail = ["junk", "", "x" * 40, "slip_ratio"][int(rng.integers(4))]
    names[which] += "\x01" + tail
    data = joint_state_packer(names)(1, 2, [0.05, 0.01, 4000.0])
    return data.replace(names[which].encode(), names[which].replace("\x01", "\x00", 1).encode(), 1)


def _raw_garbage(rng: np.random.Generator, valid: bytes) -> bytes:
    kind = int(rng.integers(6))
    if kind == 5:
        return _nul_named(rng)
    if kind == 0:
        return rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
    if kind == 1:
        return valid[:int(rng.integers(0, len(valid)))]
    if kind == 2:
        b = bytearray(valid)
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(4, len(b)))] ^= int(rng.integers(1, 256))
        return bytes(b)
    if kind == 3:  # a CDR header then an impossible sequence length
        return valid[:4] + b"\x00" * 12 + int(rng.integers(2**20, 2**32)).to_bytes(4, "little") + b"x" * 16
    return valid + rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes()  # trailing junk


class _Outputs:
    """Counts every output per (wheel, model) and every non-finite value."""

    def __init__(self, driver, qos) -> None:
        from geometry_msgs.msg import WrenchStamped
        self.lock = threading.Lock()
        self.counts: Counter = Counter()
        self.non_finite = 0
        for w in WHEELS:
            for m in MODELS:
                driver.subscribe(WrenchStamped, contract.force_topic(w, m, namespace=""),
                                 lambda msg, k=(w, m): self._on(k, msg), qos)

    def per_model(self) -> Counter:
        with self.lock:
            return Counter({m: sum(c for (w, mm), c in self.counts.items() if mm == m) for m in MODELS})

    def _on(self, key, msg) -> None:
        f, t = msg.wrench.force, msg.wrench.torque
        finite = all(map(math.isfinite, (f.x, f.y, f.z, t.x, t.y, t.z)))
        with self.lock:
            self.counts[key] += 1
            if not finite:
                self.non_finite += 1


def fuzz(n_messages: int, seed: int = 0, raw_share: float = 0.2, progress: bool = True,
         probe_empty: bool = True) -> FuzzResult:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from tyre_node.physics.state import DROP_REASONS, ChannelDefaults, InputLimits
    from tyre_node.ros.node import reliable_qos

    from soak import diag_counters
    from testing.harness import LoadDriver, NodeProcess, wait_for_count

    rng = np.random.default_rng(seed)
    limits = InputLimits()
    result = FuzzResult()
    t_start = time.monotonic()
    with NodeProcess(["-p", "qos.depth:=1000", "-p", "diagnostics.period:=0.2",
                      "-p", "diagnostics.log_throttle:=60.0"]) as proc:
        driver = LoadDriver(WHEELS, outputs=False)
        outputs = _Outputs(driver, reliable_qos(1000))
        try:
            driver.wait_ready(alive=proc.alive)
            from tyre_node.physics.tir import read_tir
            from tyre_node.resources import package_share
            tp = read_tir(package_share() / "config" / "tyres" / "PacejkaBook_Defaults.tir")
            defaults = ChannelDefaults(longitudinal_speed=float(tp["LONGVL"]), pressure=float(tp["INFLPRES"]))
            valid = JointState(name=list(REQUIRED), position=[0.05, 0.01, 4000.0])
            valid_bytes = serialize_message(valid)
            delivered = {w: 0 for w in WHEELS}
            msg = JointState()
            for i in range(n_messages):
                wheel = WHEELS[int(rng.integers(len(WHEELS)))]
                stamp = 1_700_000_000_000_000_000 + i * 250_000
                if rng.random() < raw_share:
                    data = _raw_garbage(rng, valid_bytes)
                    if not data:  # a 0-byte payload stalls this publisher's stream for good (docstring)
                        data = b"\0"
                        result.empty_replaced += 1
                    result.raw_sent += 1
                else:
                    msg.name, msg.position = random_record(rng)
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                    data = serialize_message(msg)
                driver.pubs[wheel].publish(data)
                result.sent += 1
                delivered[wheel] += 1
                reason = predict(data, defaults, limits)
                result.predicted[reason] += 1
                if reason == "malformed_cdr":
                    result.malformed_cdr += 1
                if i % 500 == 499:
                    _throttle(driver, delivered, proc, diag_counters)
                    if progress and i % 10000 == 9999:
                        print(f"  {i + 1} sent, {time.monotonic() - t_start:.0f} s", flush=True)
            # every message reaches the node's callback (raw subscription); the last ones may still be
            # in flight, or be repaired by the reliable protocol's heartbeat/NACK (seconds)
            expected_inputs = sum(delivered.values())
            wait_for_count(lambda: sum(_node_inputs(driver, diag_counters).values()), expected_inputs, proc.alive)
            values = diag_counters(driver.latest_diagnostics(time.time_ns(), timeout_s=10.0))
            for name, kv in values.items():
                if ": wheel " in name:
                    result.node_inputs += int(kv.get("inputs", 0))
                    for reason in DROP_REASONS:
                        result.node_drops[reason] += int(kv.get(f"dropped.{reason}", 0))
            answered = result.node_inputs - sum(result.node_drops.values())
            wait_for_count(lambda: min(outputs.per_model().values()), answered, proc.alive)
            time.sleep(0.5)  # anything beyond the expected count (a failure) has a chance to show
            result.outputs = outputs.per_model()
            with outputs.lock:
                result.non_finite_outputs = outputs.non_finite
            result.node_alive = proc.alive()
            result.seconds = time.monotonic() - t_start
            _judge(result, expected_inputs, proc)
            if probe_empty and result.node_alive:
                result.empty_probe = _probe_empty_payload(driver, valid_bytes, proc, diag_counters)
        finally:
            driver.close()
    return result


EMPTY_PROBE_STATES = 50


def _probe_empty_payload(driver, valid_bytes: bytes, proc, diag_counters) -> tuple[int, int]:
    """Publish one 0-byte payload and then EMPTY_PROBE_STATES valid states on wheel fl; return
    (valid states sent after it, node inputs gained on fl, the empty payload included)."""
    from testing.harness import wait_for_count
    before = _node_inputs(driver, diag_counters).get("fl", 0)
    driver.pubs["fl"].publish(b"")
    for _ in range(EMPTY_PROBE_STATES):
        driver.pubs["fl"].publish(valid_bytes)
        time.sleep(0.002)
    wait_for_count(lambda: _node_inputs(driver, diag_counters).get("fl", 0) - before, EMPTY_PROBE_STATES + 1,
                   proc.alive)
    return EMPTY_PROBE_STATES, _node_inputs(driver, diag_counters).get("fl", 0) - before


def _node_inputs(driver, diag_counters) -> dict[str, int]:
    values = diag_counters(driver.latest_diagnostics())
    return {name.rsplit("wheel ", 1)[1]: int(kv.get("inputs", 0)) for name, kv in values.items() if ": wheel " in name}


def _throttle(driver, delivered: dict[str, int], proc, diag_counters) -> None:
    """Keep the node within MAX_LAG states of us on every wheel (its history depth is 1000)."""
    deadline = time.monotonic() + 30.0
    while proc.alive() and time.monotonic() < deadline:
        inputs = _node_inputs(driver, diag_counters)
        if inputs and all(delivered[w] - inputs.get(w, 0) < MAX_LAG for w in WHEELS):
            return
        time.sleep(0.01)


def _judge(r: FuzzResult, expected_inputs: int, proc) -> None:
    """Every message sent reaches the node and is counted as an input; each input is either
    answered on all three outputs or counted as a drop under exactly the reason the documented
    rules predict."""
    if not r.node_alive:
        r.failures.append(f"the node died:\n{proc.log_text()[-3000:]}")
    if r.non_finite_outputs:
        r.failures.append(f"{r.non_finite_outputs} outputs with NaN/inf")
    r.lost = expected_inputs - r.node_inputs
    if r.lost:
        r.failures.append(f"the node counted {r.node_inputs} inputs of {expected_inputs} sent: {r.lost} lost below "
                          "the node (in DDS/rmw, before its callback; see the module docstring)")
    dropped = sum(r.node_drops.values())
    for model in MODELS:
        if r.outputs.get(model, 0) + dropped != r.node_inputs:
            r.failures.append(f"{model}: {r.outputs.get(model, 0)} outputs + {dropped} drops != {r.node_inputs} inputs")
    # non_finite_output is decided by the physics, not by the input rules: a state the rules accept
    # may still give NaN (the node counts it under that reason instead of answering)
    predicted = Counter({k: v for k, v in r.predicted.items() if k != "accepted"})
    node = Counter({k: v for k, v in r.node_drops.items() if v and k != "non_finite_output"})
    if predicted != node:
        diff = {k: (predicted.get(k, 0), node.get(k, 0))
                for k in set(predicted) | set(node) if predicted.get(k, 0) != node.get(k, 0)}
        r.failures.append(f"drop counts differ (reason: predicted, node): {diff}")
    answered = r.predicted.get("accepted", 0) - r.node_drops.get("non_finite_output", 0)
    for model in MODELS:
        if r.outputs.get(model, 0) != answered:
            r.failures.append(f"{model}: {r.outputs.get(model, 0)} outputs for {answered} accepted states "
                              f"({r.predicted.get('accepted', 0)} accepted by the rules, "
                              f"{r.node_drops.get('non_finite_output', 0)} of them non_finite_output)")


# ------------------------------------------------------------------ parameters and model files
PARAM_SECRET = "s3cr3t-line-of-a-private-file"  # noqa: S105 - planted content the node must never echo


def special_model_files(models: Path) -> None:
    """Special files behind model paths, in a folder the node may read models from: a file whose
    content is a secret (as .tir, .safetensors and its sidecar), a FIFO, a /dev/zero link, a
    folder and a regular file (for record.dir)."""
    (models / "secret.tir").write_text(f"{PARAM_SECRET}\n[MODEL]\nFITTYP = 61\n{PARAM_SECRET} = 1\n")
    (models / "secret.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{\"" + PARAM_SECRET.encode()
                                                + b"\":1}")
    (models / "secret.json").write_text(PARAM_SECRET)
    os.mkfifo(models / "fifo.tir")
    (models / "folder.tir").mkdir()
    (models / "zero.tir").symlink_to("/dev/zero")
    (models / "regular_file").write_text("not a folder\n")


def awkward_parameter_values(models: Path, outside: Path) -> list:
    """One value of every ROS parameter type (bool, integer, double, string, byte/bool/integer/
    double/string arrays) and of awkward shapes: extremes, NaN and inf, empty, NUL-holding and
    over-long strings, ~nosuchuser, a component longer than NAME_MAX, /proc/x, /dev/null, /dev/zero,
    a path outside the model folders and one climbing out of them, and the special files."""
    return [
        True, False, 0, 1, -1, 2**63 - 1, -2**63, 0.0, -0.0, 1e308, -1e308, math.nan, math.inf, -math.inf,
        5e-324, "", "x" * 5000, "a\0b", "~nosuchuser/bags", "/proc/x", "/dev/null", "/dev/zero",
        "/tmp/" + "n" * 300 + "/bags",  # noqa: S108 - a name too long, never created
        "../../../../../../etc/shadow", "/etc/shadow", str(outside),
        *(str(models / name) for name in ("secret.tir", "secret.safetensors", "fifo.tir", "folder.tir", "zero.tir",
                                          "regular_file")),
        [b"\x00", b"\xff"], [True, False], [1, 2**62], [1.5, math.nan], ["a", "b"], ["fl", "fl"], ["a\0"],
    ]


@dataclass
class ParameterProbe:
    refused: int = 0
    accepted: int = 0
    seconds: float = 0.0
    failures: list[str] = field(default_factory=list)


def probe_parameters(client, proc, names: list[str], start: dict, values: list) -> ParameterProbe:
    """Set every parameter in `names` to each value (one SetParameters request per value: the
    node validates each parameter on its own); an accepted value is set back to `start`. Fails on
    a node that dies or stops answering, and on a refusal that quotes PARAM_SECRET."""
    probe = ParameterProbe()
    t0 = time.monotonic()
    for value in values:
        try:
            results = client.set_parameters({name: value for name in names}, atomic=False)
        except TimeoutError:
            probe.failures.append(f"{value!r}: the parameter service did not answer (node alive: {proc.alive()})")
            break
        if not proc.alive():
            probe.failures.append(f"{value!r} ended the node")
            break
        ok = [name for name, r in zip(names, results, strict=True) if r.successful]
        probe.failures += [f"{name}={value!r}: the refusal quotes a file: {r.reason[:200]!r}"
                           for name, r in zip(names, results, strict=True)
                           if not r.successful and (PARAM_SECRET in r.reason or "root:" in r.reason)]
        probe.accepted += len(ok)
        probe.refused += len(names) - len(ok)
        if ok:  # set back, so that the next value meets the starting state
            back = client.set_parameters({name: start[name] for name in ok}, atomic=False)
            probe.failures += [f"{n}: setting back {start[n]!r} refused: {r.reason}"
                               for n, r in zip(ok, back, strict=True) if not r.successful]
    probe.seconds = time.monotonic() - t0
    return probe


def fuzz_parameters() -> ParameterProbe:
    """`probe_parameters` over every declared parameter against a recording node of its own, whose
    model_dirs holds the special files; then the node must still answer a state and stop cleanly."""
    import tempfile

    from tyre_node.core.params import PARAMETERS
    from tyre_node.resources import package_share

    from testing.harness import ForceClient, NodeProcess

    with tempfile.TemporaryDirectory(prefix="tyre_fuzz_params_") as tmp:
        models = Path(tmp) / "models"
        models.mkdir()
        special_model_files(models)
        outside = Path(tmp) / "outside.tir"
        outside.write_bytes((package_share() / "config" / "tyres" / "PacejkaBook_Defaults.tir").read_bytes())
        args = ["-p", f"record.dir:={Path(tmp) / 'bags'}", "-p", f"model_dirs:={models}", "-p", "wheels:=[fl]",
                "-p", "fusion.method:=linear"]
        # in the temporary folder: an accepted relative record.dir ("a\0b" reaches the node as "a": ROS
        # strings end at a NUL) records there, not into the caller's working directory
        with NodeProcess(args, cwd=tmp) as proc, ForceClient(wheels=("fl",)) as client:
            client.wait_for_node(proc=proc)
            names = [p.name for p in PARAMETERS]
            probe = probe_parameters(client, proc, names, client.get_parameters(names),
                                     awkward_parameter_values(models, outside))
            if proc.alive():
                client.publish_state("fl", {"slip_ratio": 0.03, "slip_angle": 0.02, "vertical_load": 4000.0},
                                     stamp_ns=10**9)
                try:
                    client.wait_until(lambda: client.count("fl", "fused") >= 1, 10, proc, "an answer")
                except TimeoutError:
                    probe.failures.append("no answer to a state after the parameter probes")
            code, _ = proc.stop()
            if code != 0:
                probe.failures.append(f"the node's exit code after SIGINT was {code}")
    return probe


def report(r: FuzzResult) -> str:
    lines = [f"fuzz: {r.sent} messages in {r.seconds:.1f} s ({r.raw_sent} raw CDR, {r.malformed_cdr} of them "
             f"not a JointState even zero-padded to 4 bytes -> predicted malformed_cdr)",
             f"  node alive: {r.node_alive}; inputs counted by the node: {r.node_inputs} (lost below the node: "
             f"{r.lost}); outputs: {dict(r.outputs)}; non-finite outputs: {r.non_finite_outputs}",
             f"  predicted: {dict(sorted(r.predicted.items()))}",
             f"  node drops: {dict(sorted((k, v) for k, v in r.node_drops.items() if v))} "
             f"(non_finite_output: states the input rules accept but the models cannot evaluate)"]
    if r.empty_probe is not None:
        sent, counted = r.empty_probe
        verdict = ("KNOWN rmw_fastrtps DEFECT reproduced: a 0-byte payload stalls the publisher's reliable stream"
                   if counted < sent else "the 0-byte-payload stall is gone (update the docstring and the test)")
        lines.append(f"  0-byte payload probe (fl): {sent} valid states published after it, the node counted "
                     f"{counted} inputs (payload included) -> {verdict}; 0-byte payloads drawn in the fuzz stream "
                     f"and sent as 1 NUL byte instead: {r.empty_replaced}")
    if r.parameters is not None:
        p = r.parameters
        lines.append(f"  parameters: {p.refused + p.accepted} values of every type and shape in {p.seconds:.1f} s "
                     f"({p.refused} refused, {p.accepted} accepted and set back), special files behind model paths")
    lines.append("PASS" if not r.failures else "FAIL:\n  " + "\n  ".join(r.failures))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--messages", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--raw-share", type=float, default=0.2, help="share of raw CDR garbage")
    parser.add_argument("--no-empty-probe", action="store_true", help="skip the 0-byte payload probe")
    parser.add_argument("--no-parameters", action="store_true",
                        help="skip the parameter probe (every parameter x values of every type and shape)")
    args = parser.parse_args(argv)
    result = fuzz(args.messages, args.seed, args.raw_share, probe_empty=not args.no_empty_probe)
    if not args.no_parameters:
        result.parameters = fuzz_parameters()
        result.failures += result.parameters.failures
    print(report(result))
    return 0 if not result.failures else 1


if __name__ == "__main__":
    sys.exit(main())
