"""The node's serving loop: the wheels' state and reference subscriptions, served outside rclpy's
executor.

Why: on every wake-up, rclpy's executor rebuilds its wait set from every entity of the node
(about 20: subscriptions, parameter services, timers, guard conditions), creates a timeout timer
and wraps each callback in a Task. That costs about 0.4-0.7 ms of CPU per wake-up on this
machine. This loop keeps one rcl wait set holding only the subscriptions it serves, the pattern of
rclpy's own `wait_for_message`. After each wake-up it drains what is queued on all of them. The
executor keeps the rest (parameter services, the diagnostics timer, /parameter_events), polled
without blocking every HOUSEKEEPING_PERIOD_S from a second thread: a parameter change reads,
parses and builds its new models there, so the states keep being served meanwhile, and the new
models are swapped in between two batches (the node's lock). A callback that raises is logged,
and serving goes on.

The node's mutable serving state (trackers, recorder, counters) is touched under one lock, so
that a node served by a multi-threaded executor instead is safe too.

Why not rclpy's EventsExecutor (rclpy.experimental, the C++ one in Jazzy), measured 2026-12-17
with `python -m bench.bench_node executors` (4 wheels x 1 kHz, 3 s, recording off, load average
11.6 on 2 cores from other work): echo p50 1.07 ms, 0 drops; this loop p50 3.27 ms (3.05x echo
under that load), 0 drops; the same TyreNode on EventsExecutor served none of 10340 states (every
one a drop: its raw subscriptions' callbacks, which drain what is queued, produced no output) and
did not stop on SIGINT within 10 s. So it does not hold the 4 x 1 kHz figures, and this loop stays;
rerun that bench when rclpy's EventsExecutor leaves experimental.
"""
from __future__ import annotations

import threading
import traceback
from contextlib import ExitStack, suppress
from typing import Any, Callable, Sequence

import rclpy.exceptions
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.context import Context
from rclpy.executors import ConditionReachedException, Executor, ShutdownException, TimeoutException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import get_logger
from rclpy.subscription import Subscription

HOUSEKEEPING_PERIOD_S = 0.1  # how often the executor gets the rest (a turn costs ~1-3 ms); how soon a stop is seen
HOUSEKEEPING_MAX = 16  # executor callbacks run per housekeeping turn, at most
DRAIN_MAX = 32  # messages taken per subscription and wake-up (bounds how long the lock is held)

_LOG = get_logger("tyre_node.serving")

Tagged = Sequence[tuple[Subscription, Any]]           # subscriptions, each with its tag (e.g. a wheel)
Batch = list[tuple[Any, bytes]]                        # (tag, raw message) in the order taken
Source = tuple[Tagged, Callable[[Batch], None]]        # subscriptions and their batch handler


class HandOverGroup(MutuallyExclusiveCallbackGroup):
    """A callback group that the executor serves except while a :class:`ServingLoop` runs: then
    the executor neither waits on nor calls its entities."""

    def __init__(self) -> None:
        super().__init__()
        self.taken_over = False

    def can_execute(self, entity) -> bool:
        return not self.taken_over and super().can_execute(entity)

    def beginning_execution(self, entity) -> bool:
        return not self.taken_over and super().beginning_execution(entity)


def take_one(sub: Subscription, raw: bool = True):
    """The next message queued on `sub` (CDR bytes if `raw`), or None. This is what the executor
    does itself."""
    with sub.handle:
        taken = sub.handle.take_message(sub.msg_type, raw)
    return None if taken is None else taken[0]


def take_queued(subscriptions: Tagged) -> Batch:
    """Up to DRAIN_MAX raw messages queued on each subscription, tagged, in arrival order per
    subscription."""
    batch: Batch = []
    with suppress(rclpy.exceptions.InvalidHandle, RuntimeError):  # shutting down mid-drain
        for sub, tag in subscriptions:
            for _ in range(DRAIN_MAX):
                data = take_one(sub)
                if data is None:
                    break
                batch.append((tag, data))
    return batch


class ServingLoop:
    """Serve `sources` (raw subscriptions in `group`, and the handler of their batches) from the
    calling thread, and give `executor` everything else (`wait_for_ready_callbacks(0)`) every
    `housekeeping_period_s` from a second thread. Each wake-up's batches are handled under `lock`.

    The executor is polled, not spun. Spun in a second thread (blocking in rcl_wait), it used
    90-100 % of a core at 4 wheels x 1 kHz while py-spy showed it inside rcl_wait (Fast DDS's wait
    set; the cause was not pinned down), and it competed with this loop for the GIL. Polled every
    0.1 s it costs what it cost inline (1-3 ms a turn), and a slow callback (a model build) no
    longer holds up the serving of states."""

    def __init__(self, context: Context, group: HandOverGroup, sources: Sequence[Source],
                 lock: threading.Lock, executor: Executor,
                 housekeeping_period_s: float = HOUSEKEEPING_PERIOD_S) -> None:
        self._context = context
        self._group = group
        self._sources = list(sources)
        self._subscriptions = [sub for subscriptions, _ in self._sources for sub, _ in subscriptions]
        self._lock = lock
        self._executor = executor
        self._period_s = housekeeping_period_s
        self._period_ns = int(housekeeping_period_s * 1e9)

    def run(self, keep_going: Callable[[], bool]) -> None:
        """Serve until `keep_going()` is false (checked at least every housekeeping period) or
        the context is shut down."""
        self._group.taken_over = True  # the executor leaves these subscriptions from now on
        wait_set = _rclpy.WaitSet(len(self._subscriptions), 0, 0, 0, 0, 0, self._context.handle)
        stop = threading.Event()
        housekeeper = threading.Thread(target=self._housekeep, args=(stop,), name="tyre-housekeeping",
                                       daemon=True)
        housekeeper.start()
        try:
            while keep_going() and self._context.ok() and housekeeper.is_alive():
                self._wait(wait_set, self._period_ns)
                with self._lock:
                    for subscriptions, handle in self._sources:
                        batch = take_queued(subscriptions)
                        if batch:
                            handle(batch)
        except (rclpy.exceptions.InvalidHandle, rclpy.exceptions.ROSInterruptException):
            return  # the context or a subscription went away: shutting down
        finally:
            stop.set()
            housekeeper.join()
            self._group.taken_over = False

    def _housekeep(self, stop: threading.Event) -> None:
        """The second thread: a housekeeping turn every period until `stop`."""
        while not stop.wait(self._period_s):
            try:
                self._housekeeping()
            except (rclpy.exceptions.InvalidHandle, rclpy.exceptions.ROSInterruptException, ShutdownException):
                return  # shutting down: the serving loop sees it too
            except Exception:  # noqa: BLE001 - one failing callback must not stop the node
                _LOG.error(f"a node callback failed (serving goes on):\n{traceback.format_exc()}")

    def _housekeeping(self) -> None:
        """Run what is ready in the executor (parameter services, timers, /parameter_events),
        without waiting; as `SingleThreadedExecutor.spin_once`, for up to HOUSEKEEPING_MAX."""
        for _ in range(HOUSEKEEPING_MAX):
            try:
                handler, _, _ = self._executor.wait_for_ready_callbacks(timeout_sec=0.0)
            except (TimeoutException, ConditionReachedException):
                return
            handler()
            handler.result()  # raises what the callback raised

    def _wait(self, wait_set, timeout_ns: int) -> None:
        """Block until a served subscription has data or the timeout passes (without the GIL)."""
        with ExitStack() as handles:
            handles.enter_context(self._context.handle)
            wait_set.clear_entities()
            for sub in self._subscriptions:
                handles.enter_context(sub.handle)
                wait_set.add_subscription(sub.handle)
            wait_set.wait(timeout_ns)
