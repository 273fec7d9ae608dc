"""Per-wheel health for /diagnostics: counters, input rate, live RMSE against references.

The live RMSE pairs each model output with the reference force of the same stamp (either may
arrive first; unpaired entries are kept in bounded maps) and keeps the last `window` pairs.
"""
from __future__ import annotations

import math
import time
from array import array
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from tyre_node.contract import MODELS, WRENCH_CHANNELS, rmse_key
from tyre_node.core.models import ModelInfo

_PENDING_MAX = 4096  # unpaired stamps kept per wheel (a reference more than this far behind is lost)

Six = tuple[float, float, float, float, float, float]


class ReferenceTracker:
    """Pairs outputs with references by stamp and keeps a sliding window of errors."""

    def __init__(self, window: int) -> None:
        # unpaired outputs as flat array('d') of 18: arrays are invisible to the cyclic garbage
        # collector, nested tuples are not (4 x 4096 of them made its full passes take ~20 ms)
        self._outputs: OrderedDict[int, array] = OrderedDict()
        self._references: OrderedDict[int, Six] = OrderedDict()
        self._errors: deque[np.ndarray] = deque(maxlen=window)
        self.pairs = 0
        self.references = 0

    def resize(self, window: int) -> None:
        if window != self._errors.maxlen:
            self._errors = deque(self._errors, maxlen=window)

    def add_output(self, stamp_ns: int, pacejka: Six, brush: Six, fused: Six) -> None:
        outputs = array("d", (*pacejka, *brush, *fused))
        ref = self._references.pop(stamp_ns, None)
        if ref is not None:
            self._pair(ref, outputs)
            return
        self._outputs[stamp_ns] = outputs
        if len(self._outputs) > _PENDING_MAX:
            self._outputs.popitem(last=False)

    def add_reference(self, stamp_ns: int, reference: Six) -> None:
        self.references += 1
        outputs = self._outputs.pop(stamp_ns, None)
        if outputs is not None:
            self._pair(reference, outputs)
            return
        self._references[stamp_ns] = reference
        if len(self._references) > _PENDING_MAX:
            self._references.popitem(last=False)

    def _pair(self, reference: Six, outputs: array) -> None:
        self.pairs += 1
        self._errors.append(np.subtract(np.frombuffer(outputs).reshape(3, 6), reference))  # (model, channel)

    def rmse(self) -> np.ndarray | None:
        """RMSE per (model, channel) over the window, or None without pairs."""
        if not self._errors:
            return None
        e = np.asarray(self._errors)
        return np.sqrt(np.mean(e * e, axis=0))

    @property
    def window_count(self) -> int:
        return len(self._errors)


class StampGaps:
    """Gaps in a wheel's stamp sequence: states that never reached the node (lost before it, e.g.
    overwritten in a DDS history during a burst), seen as a stamp step far longer than the usual
    one. The usual step is a running average of the steps that are not gaps."""
    GAP_FACTOR = 2.5     # a step this many times the usual one is a gap
    PAUSE_S = 1.0        # a longer gap is a pause of the sender: counted, no states estimated missing, step relearnt
    __slots__ = ("step_ns", "count", "missing", "largest_ns")

    def __init__(self) -> None:
        self.step_ns = 0.0
        self.count = 0
        self.missing = 0     # states estimated missing in the gaps up to PAUSE_S
        self.largest_ns = 0

    def add(self, dt_ns: int) -> None:
        """One step between consecutive stamps (> 0)."""
        step = self.step_ns
        if step > 0.0 and dt_ns > self.GAP_FACTOR * step:
            self.count += 1
            if dt_ns > self.largest_ns:
                self.largest_ns = dt_ns
            if dt_ns <= self.PAUSE_S * 1e9:
                self.missing += round(dt_ns / step) - 1
            else:
                self.step_ns = 0.0  # after a pause the sender may run at another rate: learn it again
        else:
            self.step_ns = dt_ns if step == 0.0 else step + 0.05 * (dt_ns - step)


class LogThrottle:
    """Which warnings get a log line: one per key (a wheel and a reason) per period, and at most
    `total` lines in all per period, so a flood on every wheel at once stays a few lines too. The
    others are counted, and the next line of their key says how many there were."""

    def __init__(self, total: int = 20) -> None:
        self.total = total
        self._last: dict[tuple[str, str], float] = {}
        self._suppressed: Counter = Counter()
        self._window_start = -1e18
        self._in_window = 0

    def admit(self, key: tuple[str, str], now_s: float, period_s: float) -> int | None:
        """None: stay quiet (counted); otherwise the count of lines left out for `key` since its last."""
        if now_s - self._last.get(key, -1e18) < period_s:
            self._suppressed[key] += 1
            return None
        if now_s - self._window_start >= period_s:
            self._window_start, self._in_window = now_s, 0
        if self._in_window >= self.total:
            self._suppressed[key] += 1
            return None
        self._in_window += 1
        self._last[key] = now_s
        return self._suppressed.pop(key, 0)


@dataclass
class WheelStats:
    """Counters of one wheel since the node started (plus the count at the last report, for rates)."""
    inputs: int = 0
    outputs: int = 0
    limited: int = 0
    references_rejected: int = 0  # NaN/inf, absurd or undeserializable references (not in the RMSE)
    references_absurd: int = 0    # of those: a value beyond bad_input.max_abs_reference
    stamp_backwards: int = 0      # accepted states stamped earlier than the one before
    transient_restarts: int = 0   # the transient slip state restarted (stamp back or gap)
    unknown_channel_states: int = 0  # accepted or not, states that named a channel the node does not know
    stamp_gaps: StampGaps = field(default_factory=StampGaps)
    drops: Counter = field(default_factory=Counter)
    last_report_inputs: int = 0
    last_report_drops: int = 0
    last_report_backwards: int = 0
    last_report_time: float = field(default_factory=time.monotonic)
    last_stamp_ns: int | None = None

    @property
    def dropped(self) -> int:
        return sum(self.drops.values())


def _kv(key: str, value: object) -> KeyValue:
    return KeyValue(key=key, value=f"{value:.6g}" if isinstance(value, float) else str(value))


def wheel_status(node_name: str, wheel: str, frame_id: str, stats: WheelStats,
                 tracker: ReferenceTracker, model: ModelInfo, now_s: float,
                 drop_reasons: Sequence[str]) -> DiagnosticStatus:
    """One wheel's DiagnosticStatus; updates the rate bookkeeping in `stats`."""
    dt = max(now_s - stats.last_report_time, 1e-9)
    rate = (stats.inputs - stats.last_report_inputs) / dt
    new_drops = stats.dropped - stats.last_report_drops
    new_backwards = stats.stamp_backwards - stats.last_report_backwards
    stats.last_report_time, stats.last_report_inputs = now_s, stats.inputs
    stats.last_report_drops = stats.dropped
    stats.last_report_backwards = stats.stamp_backwards
    values = [
        _kv("input_rate_hz", float(rate)), _kv("inputs", stats.inputs),
        _kv("outputs", stats.outputs), _kv("dropped", stats.dropped),
        *(_kv(f"dropped.{r}", stats.drops.get(r, 0)) for r in drop_reasons),
        _kv("limited", stats.limited),
        _kv("stamp_backwards", stats.stamp_backwards),
        _kv("transient_restarts", stats.transient_restarts),
        *_model_values(model),
        _kv("references", tracker.references), _kv("reference_pairs", tracker.pairs),
        _kv("references_rejected", stats.references_rejected),
        _kv("references_absurd", stats.references_absurd),
        _kv("unknown_channel_states", stats.unknown_channel_states),
        _kv("stamp_gaps", stats.stamp_gaps.count),
        _kv("stamp_gaps.missing_estimate", stats.stamp_gaps.missing),
        _kv("stamp_gaps.largest_s", stats.stamp_gaps.largest_ns / 1e9),
        _kv("rmse_window", tracker.window_count),
        *_rmse_values(tracker.rmse()),
    ]
    if new_drops > 0:
        level, message = DiagnosticStatus.WARN, f"{new_drops} inputs dropped since last report"
    elif new_backwards > 0:
        level, message = (DiagnosticStatus.WARN,
                          f"{new_backwards} stamps jumped backwards since last report")
    elif rate == 0.0:
        level, message = DiagnosticStatus.STALE, "no input"
    else:
        level, message = DiagnosticStatus.OK, f"{rate:.0f} Hz"
    return DiagnosticStatus(level=level, name=wheel_status_name(node_name, wheel), message=message,
                            hardware_id=frame_id, values=values)


def _model_values(model: ModelInfo) -> list[KeyValue]:
    """The active models, in the wheel and the node status alike."""
    return [_kv("tir", model.tir_name), _kv("tir_sha256", model.tir_sha256[:12]),
            _kv("use_mode", model.use_mode), _kv("fusion_method", model.fusion_method),
            _kv("brush_mode", model.brush_mode), _kv("pacejka_transient", model.pacejka_transient)]


def _rmse_values(rmse: np.ndarray | None) -> Iterable[KeyValue]:
    for m, model in enumerate(MODELS):
        for c, channel in enumerate(WRENCH_CHANNELS):
            value = "" if rmse is None else f"{float(rmse[m, c]):.6g}"
            yield KeyValue(key=rmse_key(model, channel), value=value)


def node_status(node_name: str, model: ModelInfo, switches: int, last_switch: str,
                recorder: dict[str, object] | None) -> DiagnosticStatus:
    """The node-wide status: active models, switch history, recorder."""
    values = [
        *_model_values(model),
        _kv("checkpoint_sha256", model.checkpoint_sha256[:12]),
        _kv("model_version", model.version), _kv("model_switches", switches),
        _kv("last_switch", last_switch),
    ]
    level, message = DiagnosticStatus.OK, "serving"
    if recorder is None:
        values.append(_kv("recorder.state", "off"))
    else:
        values.extend(_kv(f"recorder.{k}", v if v is not None else "") for k, v in recorder.items())
        if recorder.get("state") == "error":
            level, message = DiagnosticStatus.ERROR, f"recorder error: {recorder.get('error')}"
        elif int(recorder.get("dropped", 0) or 0) > 0:
            level, message = DiagnosticStatus.WARN, f"recorder dropped {recorder['dropped']} messages"
    return DiagnosticStatus(level=level, name=node_status_name(node_name), message=message,
                            hardware_id=node_name, values=values)


def wheel_status_name(node_name: str, wheel: str) -> str:
    return f"{node_name}: wheel {wheel}"


def node_status_name(node_name: str) -> str:
    return f"{node_name}: node"


def status_values(msg: DiagnosticArray) -> dict[str, dict[str, str]]:
    """{status name: {key: value}} of one DiagnosticArray: the one parser of what this module
    publishes (the demo's live summary and the tests read the node's health through it)."""
    return {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status}


def node_statuses(msg: DiagnosticArray, node_name: str) -> tuple[dict[str, str] | None, dict[str, dict[str, str]]]:
    """(the node status's values or None, {wheel: its status's values}) of the node `node_name`."""
    statuses = status_values(msg)
    prefix = wheel_status_name(node_name, "")
    wheels = {name[len(prefix):]: values for name, values in statuses.items() if name.startswith(prefix)}
    return statuses.get(node_status_name(node_name)), wheels


def diagnostic_array(stamp, statuses: Sequence[DiagnosticStatus]) -> DiagnosticArray:
    msg = DiagnosticArray(status=list(statuses))
    msg.header.stamp = stamp
    return msg


def finite6(values: Sequence[float]) -> bool:
    isfinite = math.isfinite
    return all(isfinite(x) for x in values)
