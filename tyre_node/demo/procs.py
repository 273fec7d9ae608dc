"""Child processes (of the demo, and of the tests through `tools/testing/harness.py`): the one
process supervisor of the package. Each child runs in its own session and process group, so a
signal reaches everything it spawned and a Ctrl-C in the terminal reaches only the demo, which then
stops the children in order: SIGINT (a clean ROS shutdown: the node closes its recording), then
SIGTERM, then SIGKILL to the whole group. `Children` also turns SIGTERM / SIGHUP of the demo into a
KeyboardInterrupt, so that its `finally` runs.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Mapping, Sequence


class ChildFailed(RuntimeError):
    """A child exited with an error or did not come up; the message says which and why."""


class ChildProcess:
    """One child process; output to `log_path` (or inherited when log_path is None)."""

    def __init__(self, name: str, argv: Sequence[str], log_path: Path | None,
                 env: Mapping[str, str] | None = None, cwd: Path | None = None) -> None:
        self.name, self.argv, self.log_path = name, list(argv), log_path
        self.env, self.cwd = dict(os.environ if env is None else env), cwd
        self.proc: subprocess.Popen | None = None
        self._log = None

    def start(self) -> "ChildProcess":
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(  # noqa: S603 — an argv list (no shell) the demo builds from sys.executable
            self.argv, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT if self._log else None,
            env=self.env, cwd=self.cwd, start_new_session=True)
        return self

    @property
    def pid(self) -> int:
        if self.proc is None:
            raise ChildFailed(f"{self.name} was never started")
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait(self, timeout: float) -> int:
        """Wait for the child to exit by itself; ChildFailed if it is still running after timeout."""
        if self.proc is None:
            raise ChildFailed(f"{self.name} was never started")
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise ChildFailed(f"{self.name} did not finish within {timeout:.0f} s") from None

    def stop(self, grace_s: float = 10.0, term_s: float = 5.0) -> tuple[int | None, str]:
        """SIGINT, then SIGTERM after grace_s, then SIGKILL (whole group) after term_s.
        Returns (exit code, how it ended: exited / SIGINT / SIGTERM / SIGKILL)."""
        if self.proc is None:
            return None, "never started"
        how = "exited"
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, term_s), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            how = sig.name
            if self.signal_and_wait(sig, wait_s) is not None:
                break
        self.kill()
        return self.proc.poll(), how

    def signal_and_wait(self, sig: int, timeout: float, group: bool = True) -> int | None:
        """Send `sig` to the child's group (or, `group=False`, to the child alone) and wait up to
        `timeout` s: its exit code, or None if it is still running."""
        if self.proc is None:
            raise ChildFailed(f"{self.name} was never started")
        if self.proc.poll() is None:
            if group:
                self._signal_group(sig)
            else:
                self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill(self) -> None:
        """SIGKILL to the whole group (a grandchild the child left goes too); closes the log."""
        if self.proc is not None:
            self._signal_group(signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=5.0)
        if self._log is not None:
            self._log.close()
            self._log = None

    def _signal_group(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, sig)

    def log_text(self) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def log_tail(self, lines: int = 25) -> str:
        return "\n".join(self.log_text().splitlines()[-lines:])

    def check_alive(self) -> None:
        """ChildFailed (with the end of its log) if the child has exited."""
        if self.proc is not None and self.proc.poll() is not None:
            raise ChildFailed(f"{self.name} exited unexpectedly with code {self.proc.returncode}; "
                              f"end of its log ({self.log_path}):\n{self.log_tail()}")


class Children:
    """Every child the demo started; `stop_all()` (also on context exit) stops them newest first."""

    def __init__(self) -> None:
        self.children: list[ChildProcess] = []
        self._old_handlers: dict[int, object] = {}

    def start(self, child: ChildProcess) -> ChildProcess:
        self.children.append(child)
        return child.start()

    def stop(self, child: ChildProcess, grace_s: float = 10.0) -> tuple[int | None, str]:
        result = child.stop(grace_s=grace_s)
        if child in self.children:
            self.children.remove(child)
        return result

    def stop_all(self) -> None:
        while self.children:
            self.children.pop().stop(grace_s=5.0)

    def __enter__(self) -> "Children":
        for sig in (signal.SIGTERM, signal.SIGHUP):
            with contextlib.suppress(ValueError):  # not the main thread (e.g. under a test runner thread)
                self._old_handlers[sig] = signal.signal(sig, _raise_interrupt)
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop_all()
        finally:
            for sig, handler in self._old_handlers.items():
                signal.signal(sig, handler)


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


def wait_until(predicate, timeout: float, what: str, children: Sequence[ChildProcess] = (),
               poll_s: float = 0.05) -> None:
    """Poll `predicate` until true; ChildFailed on timeout or when one of `children` exits."""
    deadline = time.monotonic() + timeout
    while not predicate():
        for child in children:
            child.check_alive()
        if time.monotonic() > deadline:
            raise ChildFailed(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(poll_s)
