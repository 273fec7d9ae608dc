"""`TyreNode`: per wheel, JointState state in -> Magic Formula, brush and fused WrenchStamped out.

Topics: docs/DESIGN.md's topic contract (spelled in `tyre_node.contract`), relative, so they live
in the node's namespace; all reliable, depth `qos.depth`.

The active models live in one immutable `ModelBundle`. Parameter changes use Jazzy's callbacks as
they are meant: the on-set callback validates, and its validation is building the complete new
bundle (parsing a .tir and a checkpoint is what proves them valid); it changes nothing the node
serves, and a refusal leaves the parameters as they were. The post-set callback, called only once
rclpy has set them, swaps in what on-set built (the single `self._bundle` reference). No pre-set
callback: it exists to change the list being set, and no parameter here implies another. Each state
callback reads the bundle reference once, so every output comes entirely from the old or entirely
from the new bundle.

`run_node` serves the state and reference subscriptions with its own wait loop
(:mod:`tyre_node.ros.serving`), which polls the executor for the rest. A node that is only added
to an executor is served entirely by it. Either way, the serving state (statistics, trackers,
recorder) is changed under `self._serve_lock`. A process that embeds the node should set
OPENBLAS_NUM_THREADS=1 before numpy is imported, as `tyre node` does (see `cli/node.py`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import gc
import json
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import rclpy
import rclpy.exceptions
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterEvent,
    SetParametersResult,
)
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from tyre_node import __version__, contract
from tyre_node.cdr import decode_joint_state, joint_state_names, screen_joint_state, wrench_stamped_packer
from tyre_node.contract import BRUSH, FUSED, FUSED_STD, NODE_NAME, PACEJKA
from tyre_node.core.models import ModelBuildError, ModelBundle, build_bundle
from tyre_node.core.params import (
    PARAMETERS,
    ConfigError,
    NodeConfig,
    ParamSpec,
    config_from_values,
    params_files_from_ros_args,
)
from tyre_node.fusion.inference import ROAD_FRICTION_CHANNEL, friction_fallback
from tyre_node.physics.state import DROP_REASONS, parse_state
from tyre_node.ros import diagnostics as diag
from tyre_node.ros.serving import Batch, HandOverGroup, ServingLoop, take_queued

# Unknown channel names remembered per wheel (each is warned about once while there is room; beyond
# it, the warning is only throttled): a sender of ever new names must not grow the node's memory.
MAX_REMEMBERED_UNKNOWN = 256
MAX_LOGGED_NAMES = 8  # unknown names quoted in one warning line, each cut to 64 characters


def reliable_qos(depth: int) -> QoSProfile:
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


@dataclass
class WheelContext:
    """Mutable per-wheel state of the node (changed under the node's serving lock)."""
    index: int
    name: str
    state_sub: Any = None
    state_topic: str = ""
    reference_topic: str = ""
    reference_sub: Any = None
    publishers: dict[str, Any] = field(default_factory=dict)
    output_topics: dict[str, str] = field(default_factory=dict)
    packer: Any = None            # CDR packer for this wheel's frame_id
    packer_frame: str | None = None
    stats: diag.WheelStats = field(default_factory=diag.WheelStats)
    tracker: diag.ReferenceTracker = field(default_factory=lambda: diag.ReferenceTracker(1000))
    wheel_state: Any = None
    state_model: Any = None  # the WheelModel `wheel_state` belongs to
    warned_unknown: set[str] = field(default_factory=set)  # at most MAX_REMEMBERED_UNKNOWN names


class _Accepted(NamedTuple):
    """A parameter change the on-set callback validated, with what it built, for the post-set one."""
    names: list[str]
    old: ModelBundle
    bundle: ModelBundle
    recorder: Any


class _Evaluated(NamedTuple):
    """A state whose physics is evaluated, waiting for its batch's fusion."""
    ctx: WheelContext
    sec: int
    nanosec: int
    stamp_ns: int
    values: Any   # the parsed StateValues
    out: Any      # its physics.wheel.WheelOutput
    friction_observed: bool  # the state carried road_friction (else the learned fusion serves the MF)


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.low is not None and not isinstance(spec.default, bool):
        if isinstance(spec.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                         to_value=float(spec.high))]
        elif isinstance(spec.default, int):
            d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high))]
    return d


class TyreNode(Node):
    """The tyre force node. `profile_dirs`: folders of the params files, for relative paths."""

    def __init__(self, profile_dirs: Sequence[Path] = (), **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self._profile_dirs = [Path(p) for p in profile_dirs]
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, _descriptor(spec))
        cfg = config_from_values(self._parameter_values())
        self._bundle: ModelBundle = build_bundle(cfg, self._profile_dirs, version=1)
        self._switches = 0
        self._last_switch = "none"
        self._recorder = None
        self._serve_lock = threading.Lock()
        self._serving_group = HandOverGroup()  # the wheels' subscriptions, see serving_loop()
        self._log_throttle = diag.LogThrottle()
        self._qos = reliable_qos(cfg.qos_depth)
        self._wheels = [self._make_wheel(i, w, cfg) for i, w in enumerate(cfg.wheels)]
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._qos)
        # Recording starts before the subscriptions exist: once a client sees the node take its
        # states, every one of them is recorded (and a stop signal never finds it half set up).
        self._swap_in(self._recorder_for(cfg, None, self._bundle))
        try:
            for ctx in self._wheels:
                self._subscribe_wheel(ctx)
            self._param_events_sub = self.create_subscription(
                ParameterEvent, contract.PARAMETER_EVENTS_TOPIC, self._on_parameter_event,
                reliable_qos(1000))
            self._diag_timer = self.create_timer(cfg.diagnostics_period, self.publish_diagnostics)
            self._accepted: _Accepted | None = None
            self.add_on_set_parameters_callback(self._validate_parameters)
            self.add_post_set_parameters_callback(self._apply_parameters)
        except BaseException:
            self.close()  # the recording (if any) is closed cleanly
            raise
        self.get_logger().info(
            f"serving wheels {list(cfg.wheels)}: tir {self._bundle.info.tir_name} "
            f"(sha256 {self._bundle.info.tir_sha256[:12]}), use_mode {cfg.use_mode}, "
            f"fused = {cfg.fusion_method}")

    # ------------------------------------------------------------------ set-up
    def _parameter_values(self) -> dict[str, Any]:
        return {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}

    def _make_wheel(self, index: int, name: str, cfg: NodeConfig) -> WheelContext:
        """A wheel's publishers and topic names; its subscriptions come later (_subscribe_wheel)."""
        ctx = WheelContext(index=index, name=name, tracker=diag.ReferenceTracker(cfg.rmse_window))
        for model in contract.OUTPUTS:
            pub = self.create_publisher(WrenchStamped, contract.force_topic(name, model), self._qos)
            ctx.publishers[model] = pub
            ctx.output_topics[model] = pub.topic_name
        ctx.state_topic = self.resolve_topic_name(contract.state_topic(name))
        ctx.reference_topic = self.resolve_topic_name(contract.reference_topic(name))
        return ctx

    def _subscribe_wheel(self, ctx: WheelContext) -> None:
        # raw: the callbacks get the CDR bytes as received. The recorder stores those bytes, and
        # the node deserializes them itself, so a message that does not deserialize is a counted
        # drop (malformed_cdr) instead of something the executor silently loses.
        ctx.state_sub = self.create_subscription(
            JointState, ctx.state_topic, lambda data, c=ctx: self._on_state(c, data), self._qos,
            callback_group=self._serving_group, raw=True)
        ctx.reference_sub = self.create_subscription(
            WrenchStamped, ctx.reference_topic, lambda data, c=ctx: self._on_reference(c, data),
            self._qos, callback_group=self._serving_group, raw=True)

    def serving_loop(self, executor: Executor) -> ServingLoop:
        """A loop that serves the wheels' subscriptions itself, with far less overhead per wake-up
        than the executor, and polls `executor` (to which this node is added) for the rest (see
        :mod:`tyre_node.ros.serving`)."""
        sources = [(self._state_subscriptions(), self._handle_states),
                   (self._reference_subscriptions(), self._handle_references)]
        return ServingLoop(self.context, self._serving_group, sources, self._serve_lock, executor)

    def _state_subscriptions(self) -> list[tuple[Any, WheelContext]]:
        return [(c.state_sub, c) for c in self._wheels]

    def _reference_subscriptions(self) -> list[tuple[Any, WheelContext]]:
        return [(c.reference_sub, c) for c in self._wheels]

    # ------------------------------------------------------------------ hot path
    def _on_state(self, ctx: WheelContext, data: bytes) -> None:
        """(Executor-served only.) Serve this state and what is already queued on every wheel's
        state subscription as one batch (a sim publishes all wheels at once)."""
        with self._serve_lock:
            self._handle_states([(ctx, data), *take_queued(self._state_subscriptions())])

    def _on_reference(self, ctx: WheelContext, data: bytes) -> None:
        with self._serve_lock:
            self._handle_references([(ctx, data), *take_queued(self._reference_subscriptions())])

    def _handle_states(self, batch: Batch) -> None:
        """Serve a batch of (wheel, state message): the physics of each in order, the fusion of all
        in one pass, then each one's three outputs published and recorded."""
        bundle = self._bundle  # read once: this batch is evaluated by exactly this bundle
        recorder = self._recorder
        evaluated = [e for ctx, data in batch if (e := self._evaluate(ctx, data, bundle, recorder))]
        if not evaluated:
            return
        try:
            fused, std = bundle.fuse([(e.values, e.out) for e in evaluated])
        except Exception as exc:  # noqa: BLE001 - no input may crash the node
            for e in evaluated:
                e.ctx.state_model = None
                self._drop(e.ctx, "non_finite_output", f"fusion failed: {exc}", bundle)
            return
        if bundle.config.fusion_method == "learned":
            observed = [e.friction_observed for e in evaluated]
            fused = friction_fallback(fused, [e.out.pacejka for e in evaluated], observed)
            if std is not None:  # the Magic Formula's value has no calibrated std: none is published for it
                std = [s if o else None for s, o in zip(std, observed, strict=True)]
        for e, wrench, sigma in zip(evaluated, fused, std or [None] * len(fused), strict=True):
            self._publish(e, wrench, sigma, bundle, recorder)

    def _evaluate(self, ctx: WheelContext, data: bytes, bundle: ModelBundle,
                  recorder: Any) -> "_Evaluated | None":
        """Record, decode, check and evaluate one state's physics; None if it is dropped."""
        stats = ctx.stats
        stats.inputs += 1
        limits = bundle.config.limits
        # far too big to be a state: refused unread (and an oversized one unrecorded: the recorder's
        # queue is bounded in messages, not bytes), so that it costs no other wheel a state
        screened = screen_joint_state(data, limits.max_state_bytes, limits.max_channels)
        if recorder is not None and (screened is None or screened[0] != "oversized_state"):
            recorder.write(ctx.state_topic, data, time.time_ns())
        if screened is not None:
            self._drop(ctx, screened[0], screened[1], bundle)
            return None
        try:
            sec, nanosec, names, positions = read_joint_state(data)
        except Exception as exc:  # noqa: BLE001 - any byte string may arrive on a raw subscription
            self._drop(ctx, "malformed_cdr", f"not a JointState: {exc}", bundle)
            return None
        parsed = parse_state(names, positions, bundle.defaults, limits)
        if parsed.unknown:
            self._warn_unknown(ctx, parsed.unknown, bundle)
        if parsed.values is None:
            self._drop(ctx, parsed.reason, parsed.detail, bundle)
            return None
        stamp_ns = sec * 1_000_000_000 + nanosec
        last = stats.last_stamp_ns
        if last is not None:
            if stamp_ns < last:
                stats.stamp_backwards += 1
            elif stamp_ns > last:
                stats.stamp_gaps.add(stamp_ns - last)
        stats.last_stamp_ns = stamp_ns
        if ctx.state_model is not bundle.physics.wheel_model:
            ctx.wheel_state, ctx.state_model = bundle.new_state(), bundle.physics.wheel_model
        had_state = ctx.wheel_state.last_stamp_ns is not None
        try:
            out = bundle.step(ctx.wheel_state, parsed.values, stamp_ns)
        except Exception as exc:  # noqa: BLE001 - no input may crash the node
            ctx.state_model = None  # restart the transient state: it may hold garbage now
            self._drop(ctx, "non_finite_output", f"evaluation failed: {exc}", bundle)
            return None
        if out.restarted and had_state:
            stats.transient_restarts += 1
        # One sum is finite exactly when all its terms are (NaN and inf propagate; forces that
        # could overflow a double are far beyond the bad-input limits).
        if not math.isfinite(sum(out.pacejka) + sum(out.brush)):
            ctx.state_model = None
            self._drop(ctx, "non_finite_output", "the models produced NaN/inf", bundle)
            return None
        return _Evaluated(ctx, sec, nanosec, stamp_ns, parsed.values, out, ROAD_FRICTION_CHANNEL in names)

    def _publish(self, e: "_Evaluated", fused: Sequence[float], std: Sequence[float] | None,
                 bundle: ModelBundle, recorder: Any) -> None:
        """Publish and record one evaluated state's three outputs, and the fused force's standard
        deviation when the method has one (serialized once each)."""
        ctx = e.ctx
        if not math.isfinite(sum(fused) if std is None else sum(fused) + sum(std)):
            ctx.state_model = None
            self._drop(ctx, "non_finite_output", "the fusion produced NaN/inf", bundle)
            return
        frame_id = bundle.frame_ids[ctx.index]
        if ctx.packer_frame != frame_id:
            ctx.packer, ctx.packer_frame = wrench_stamped_packer(frame_id), frame_id
        pack = ctx.packer
        publishers, topics = ctx.publishers, ctx.output_topics
        pacejka, brush = e.out.pacejka, e.out.brush
        # fused first: it is the output clients wait for (its latency is the one measured)
        outputs = [(FUSED, fused), (PACEJKA, pacejka), (BRUSH, brush)]
        if std is not None:
            outputs.append((FUSED_STD, std))
        for model, values in outputs:
            out = pack(e.sec, e.nanosec, values)  # serialized once: published and recorded as is
            publishers[model].publish(out)
            if recorder is not None:
                recorder.write(topics[model], out, time.time_ns())
        stats = ctx.stats
        stats.outputs += 1
        if e.out.limited:
            stats.limited += 1
        ctx.tracker.add_output(e.stamp_ns, pacejka, brush, fused)

    def _handle_references(self, batch: Batch) -> None:
        recorder, limit = self._recorder, self._bundle.config.limits.max_abs_reference
        for ctx, data in batch:
            if recorder is not None:
                recorder.write(ctx.reference_topic, data, time.time_ns())
            try:
                msg = deserialize_message(data, WrenchStamped)
            except Exception:  # noqa: BLE001 - untrusted bytes
                ctx.stats.references_rejected += 1
                continue
            f, t = msg.wrench.force, msg.wrench.torque
            values = (f.x, f.y, f.z, t.x, t.y, t.z)
            if not diag.finite6(values):
                ctx.stats.references_rejected += 1
                continue
            if max(map(abs, values)) > limit:  # 1e300 would make the live RMSE inf for a whole window
                ctx.stats.references_rejected += 1
                ctx.stats.references_absurd += 1
                continue
            ctx.tracker.add_reference(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, values)

    def _drop(self, ctx: WheelContext, reason: str, detail: str, bundle: ModelBundle) -> None:
        ctx.stats.drops[reason] += 1
        self._warn(ctx, reason, f"dropped a state ({reason}: {detail})", bundle)

    def _warn_unknown(self, ctx: WheelContext, names: tuple[str, ...], bundle: ModelBundle) -> None:
        """Warn about unknown channel names once each, within a bounded memory of names."""
        ctx.stats.unknown_channel_states += 1
        remembered = ctx.warned_unknown
        new = [n for n in names if n not in remembered]
        if not new:
            return
        shown = [n if len(n) <= 64 else n[:64] + "..." for n in new[:MAX_LOGGED_NAMES]]
        more = f" and {len(new) - len(shown)} more" if len(new) > len(shown) else ""
        if self._warn(ctx, "unknown_channel", f"ignoring unknown state channel(s) {shown}{more}", bundle):
            room = MAX_REMEMBERED_UNKNOWN - len(remembered)
            if room > 0:  # names not remembered (no room, or not logged yet) are warned about again, throttled
                remembered.update(new[:min(room, len(shown))])

    def _warn(self, ctx: WheelContext, key: str, text: str, bundle: ModelBundle) -> bool:
        """A warning about one wheel's input, throttled per wheel and reason and in total; True if logged."""
        left_out = self._log_throttle.admit((ctx.name, key), time.monotonic(), bundle.config.log_throttle)
        if left_out is None:
            return False
        suffix = f" ({left_out} more since the last such line)" if left_out else ""
        self.get_logger().warning(f"wheel {ctx.name}: {text}{suffix}")
        return True

    # ------------------------------------------------------------------ diagnostics
    def publish_diagnostics(self) -> DiagnosticArray:
        with self._serve_lock:  # once a second: the whole message in one critical section
            bundle = self._bundle
            now_s = time.monotonic()
            statuses = [diag.wheel_status(self.get_fully_qualified_name(), ctx.name,
                                          bundle.frame_ids[ctx.index], ctx.stats, ctx.tracker,
                                          bundle.info, now_s, DROP_REASONS)
                        for ctx in self._wheels]
            recorder = self._recorder
            statuses.append(diag.node_status(self.get_fully_qualified_name(), bundle.info,
                                             self._switches, self._last_switch,
                                             None if recorder is None else dataclasses.asdict(recorder.status())))
            msg = diag.diagnostic_array(self.get_clock().now().to_msg(), statuses)
            self._diag_pub.publish(msg)
            if recorder is not None:
                recorder.write(self._diag_pub.topic_name, msg, time.time_ns())
        return msg

    def _on_parameter_event(self, msg: ParameterEvent) -> None:
        with self._serve_lock:
            recorder = self._recorder
            if recorder is not None and msg.node == self.get_fully_qualified_name():
                recorder.write(contract.PARAMETER_EVENTS_TOPIC, msg, time.time_ns())

    # ------------------------------------------------------------------ switching
    def _validate_parameters(self, changed: list[Parameter]) -> SetParametersResult:
        """On-set: accept the change only if it makes a complete working node. The new model
        bundle and recorder are built here (that is the validation of a .tir or checkpoint) and
        kept for `_apply_parameters`; nothing the node serves changes yet. No parameter value of
        any type may end the process, so whatever escapes is a refusal too."""
        try:
            return self._validate(changed)
        except Exception as exc:  # noqa: BLE001 - nothing may escape the parameter service
            self._accepted = None
            reason = f"the change cannot be made: {type(exc).__name__}: {exc}"
            self.get_logger().error(f"refused parameter change: {reason}")
            return SetParametersResult(successful=False, reason=reason)

    def _validate(self, changed: list[Parameter]) -> SetParametersResult:
        values = self._parameter_values()
        for p in changed:
            values[p.name] = p.value
        names = sorted(p.name for p in changed)
        old = self._bundle
        self._accepted = None
        try:
            cfg = config_from_values(values)
            with _serving_first():
                bundle = build_bundle(cfg, self._profile_dirs, old.info.version + 1, previous=old)
        except (ConfigError, ModelBuildError) as exc:
            self.get_logger().warning(f"refused parameter change {names}: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        except Exception as exc:  # noqa: BLE001 - nothing may escape the parameter service
            reason = f"the new models cannot be built: {type(exc).__name__}: {exc}"
            self.get_logger().error(f"refused parameter change {names}: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        try:
            new_recorder = self._recorder_for(cfg, old, bundle)
        except (ValueError, OSError) as exc:  # e.g. an unknown message type, a bad folder
            self.get_logger().warning(f"refused parameter change {names}: recording: {exc}")
            return SetParametersResult(successful=False, reason=f"recording: {exc}")
        self._accepted = _Accepted(names, old, bundle, new_recorder)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, changed: list[Parameter]) -> None:
        """Post-set: the parameters are set; swap in what `_validate_parameters` built for them."""
        accepted, self._accepted = self._accepted, None
        if accepted is None or accepted.names != sorted(p.name for p in changed):
            return  # not a change this node validated (cannot happen: one on-set callback)
        try:
            self._switch_to(accepted)
        except Exception as exc:  # noqa: BLE001 - nothing may escape the parameter service
            self.get_logger().error(f"applying the parameter change failed: {type(exc).__name__}: {exc}")

    def _switch_to(self, accepted: _Accepted) -> None:
        old, bundle, cfg = accepted.old, accepted.bundle, accepted.bundle.config
        model_changed = bundle.info != dataclasses.replace(old.info, version=bundle.info.version) \
            or bundle.physics is not old.physics or cfg.linear_w != old.config.linear_w \
            or (cfg.sigmoid_s, cfg.sigmoid_c) != (old.config.sigmoid_s, old.config.sigmoid_c)
        self._swap_in(accepted.recorder, bundle)
        if model_changed:
            names = ", ".join(accepted.names)
            self._switches += 1
            self._last_switch = f"{time.strftime('%Y-%m-%dT%H:%M:%S')} v{bundle.info.version} {names}"
            self.get_logger().info(
                f"model switch #{self._switches} ({names}): tir {bundle.info.tir_name} "
                f"({bundle.info.tir_sha256[:12]}), use_mode {cfg.use_mode}, brush {cfg.brush_mode}, "
                f"fused = {cfg.fusion_method}")

    # ------------------------------------------------------------------ recording
    def _recorder_for(self, cfg: NodeConfig, old: ModelBundle | None, bundle: ModelBundle):
        """The recorder that should run under `bundle`: the current one, None, or a new one (not
        yet started). A new tyre or checkpoint starts a new recording, so that each bag's
        provenance names the models that produced it."""
        if not cfg.record.enabled:
            return None
        current = self._recorder
        if current is not None and old is not None and old.config.record == cfg.record \
                and old.physics is bundle.physics \
                and old.info.checkpoint_sha256 == bundle.info.checkpoint_sha256:
            return current
        return self._make_recorder(cfg, bundle)

    def _swap_in(self, recorder, bundle: ModelBundle | None = None) -> None:
        """Make `recorder` (started here if new) and `bundle` current in one critical section, so
        that every state a bundle evaluates is recorded in a bag with that bundle's provenance."""
        old = self._recorder
        started = recorder is not None and recorder is not old
        if started:
            recorder.start()  # outside the lock: it starts the writer process
        with self._serve_lock:
            if bundle is not None:
                for ctx in self._wheels:
                    ctx.tracker.resize(bundle.config.rmse_window)
                self._bundle = bundle  # the atomic swap
            self._recorder = recorder
        if old is not None and old is not recorder:
            _close_in_background(old)
        if started:
            self.get_logger().info(f"recording to {recorder.status().path}")

    def _make_recorder(self, cfg: NodeConfig, bundle: ModelBundle):
        from tyre_node.bag.qos import qos_yaml_from_rclpy
        from tyre_node.bag.recorder import Recorder, RecorderConfig, writable_folder

        rec = cfg.record
        recorder = Recorder(
            RecorderConfig(directory=writable_folder(rec.dir), name=NODE_NAME,
                           max_bytes=rec.max_bytes, max_duration_s=rec.max_duration,
                           flush_period_s=rec.flush_period, queue_size=rec.queue_size,
                           compression=rec.compression),
            provenance=self._provenance(bundle),
            attachments={bundle.physics.tyre.name: bundle.physics.tyre.text.encode()})
        qos = qos_yaml_from_rclpy(self._qos)
        for ctx in self._wheels:
            recorder.add_topic(ctx.state_topic, contract.STATE_TYPE, qos)
            recorder.add_topic(ctx.reference_topic, contract.WRENCH_TYPE, qos)
            for model in contract.OUTPUTS:
                recorder.add_topic(ctx.output_topics[model], contract.WRENCH_TYPE, qos)
        recorder.add_topic(self._diag_pub.topic_name, contract.DIAGNOSTICS_TYPE, qos)
        recorder.add_topic(contract.PARAMETER_EVENTS_TOPIC, contract.PARAMETER_EVENT_TYPE,
                           qos_yaml_from_rclpy(reliable_qos(1000)))
        return recorder

    def _provenance(self, bundle: ModelBundle) -> dict[str, str]:
        return {
            "package": "tyre_node", "package_version": __version__,
            "node": self.get_fully_qualified_name(),
            "parameters": json.dumps(bundle.config.values, sort_keys=True),
            "tir_name": bundle.physics.tyre.name, "tir_sha256": bundle.physics.tyre.sha256,
            "tir_path": str(bundle.physics.tir_path),
            "use_mode": str(bundle.config.use_mode), "fusion_method": bundle.config.fusion_method,
            "checkpoint": bundle.config.fusion_checkpoint,
            "checkpoint_sha256": bundle.info.checkpoint_sha256,
        }

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        """Stop recording (drains the queue, finishes the file)."""
        with self._serve_lock:
            recorder, self._recorder = self._recorder, None
        if recorder is not None:
            recorder.close()


def read_joint_state(data: bytes) -> tuple[int, int, Sequence[str], Sequence[float]]:
    """(sec, nanosec, names, positions) of JointState CDR bytes; raises if they are not one.
    Plain messages take the direct decoder (a third of rclpy's cost); the rest go to rclpy, and
    their names are then taken from the bytes (`joint_state_names`): rclpy's strings end at an
    embedded NUL, so `slip_ratio\\0junk` would pass for `slip_ratio`."""
    fields = decode_joint_state(data)
    if fields is not None:
        return fields
    msg = deserialize_message(data, JointState)
    names = joint_state_names(data)
    if names is None or len(names) != len(msg.name):
        raise ValueError("its channel names are not readable CDR strings")
    return msg.header.stamp.sec, msg.header.stamp.nanosec, names, msg.position


BUILD_SWITCH_INTERVAL_S = 0.0002


@contextlib.contextmanager
def _serving_first():
    """While a model is built (in the housekeeping thread, holding the GIL for its pure-Python
    parse), hand the GIL back to the serving thread within 0.2 ms instead of Python's 5 ms: each
    publish of the serving thread releases the GIL, and waiting 5 ms to get it back after each one
    made the p99 latency of 4 wheels x 100 Hz 64 ms while a 0.45 MB .tir was parsed (17 ms
    otherwise)."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(BUILD_SWITCH_INTERVAL_S)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)


def _close_in_background(recorder) -> None:
    """Closing drains the queue; do it off the executor so serving continues meanwhile."""
    threading.Thread(target=recorder.close, name="recorder-close", daemon=False).start()


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP (the terminal closed) request a stop, taken between two callbacks
    and never inside one (so a state's three outputs are published and recorded together, and a
    signal during start-up does not leave a half-built node); a second signal stops at once
    (KeyboardInterrupt). Either way the recording is closed cleanly (summary, metadata.yaml)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.requested = False

    def install(self) -> None:
        for sig in self.SIGNALS:
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True


def run_node(ros_args: Sequence[str]) -> int:
    """Run the node until SIGINT/SIGTERM/SIGHUP; 0 on a clean stop, 2 on a configuration error.

    This is `rclpy.spin(node)` with three changes, each for a reason measured or tested: the stop
    signals are the node's own (`StopSignals`: rclpy's handlers shut the context down inside a
    callback, and leave SIGHUP alone), the wheels are served by `ServingLoop` (ros/serving.py), and
    the start-up objects are frozen out of the cyclic garbage collector."""
    from tyre_node.bag.recorder import RecordDirError

    stop = StopSignals()
    stop.install()  # before rclpy.init: a signal from now on is a requested stop
    try:
        rclpy.init(args=[NODE_NAME, *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 — rclpy raises its own RCLError types for bad --ros-args
        print(f"tyre node: invalid ROS arguments: {exc}", file=sys.stderr)
        return 2
    node = None
    try:
        try:
            node = TyreNode(profile_dirs=[f.parent for f in params_files_from_ros_args(ros_args)])
        except KeyboardInterrupt:
            return 0  # a second stop signal while starting up: nothing was served yet
        except (ConfigError, ModelBuildError, RecordDirError, OSError,
                rclpy.exceptions.InvalidParameterValueException) as exc:
            print(f"tyre node: {exc}", file=sys.stderr)
            return 2
        except rclpy.exceptions.InvalidParameterTypeException as exc:
            print(f"tyre node: {exc} (write floats with a decimal point)", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        # Start-up objects (modules, models, rclpy) are never garbage: freezing them keeps the
        # cyclic collector's full passes short (unfrozen, one took 84 ms and stalled serving).
        gc.collect()
        gc.freeze()
        with contextlib.suppress(KeyboardInterrupt):  # a second stop signal: stop at once
            node.serving_loop(executor).run(lambda: not stop.requested)
        return 0
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
