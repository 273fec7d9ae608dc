"""The tyre node seen from inside another program (the demo's monitor, the test client): a client
node of its own (`ClientNode`: own rclpy context, spun on a thread) and the tyre node's parameters
through rclpy's `AsyncParameterClient` (`RemoteParameters`, the one parameter client of the package
and its tools)."""
from __future__ import annotations

import contextlib
import threading
import time
from typing import Any, Sequence

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.signals import SignalHandlerOptions


class ClientNode:
    """An rclpy node in a context of its own, spun by an executor on a daemon thread once `spin()`
    is called; `close()` stops it. No rclpy signal handlers: the program keeps its own (the demo
    turns SIGINT / SIGTERM into KeyboardInterrupt and closes its clients in order)."""

    def __init__(self, name: str, namespace: str = "/") -> None:
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name, namespace=namespace or "/", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._thread: threading.Thread | None = None

    def spin(self, thread_name: str) -> None:
        """Serve the node's subscriptions and clients (created by now) on a thread."""
        self.executor.add_node(self.node)
        thread = threading.Thread(target=self._spin, name=thread_name, daemon=True)
        thread.start()  # `_thread` set once started: a signal inside start() must not make close() join it
        self._thread = thread

    def _spin(self) -> None:
        with contextlib.suppress(Exception):  # the context was shut down while spinning
            self.executor.spin()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class RemoteParameters:
    """Get and set the parameters of the node `target` (fully qualified name). The caller's node
    must be spun by an executor in another thread (the futures complete there)."""

    def __init__(self, node: Node, target: str) -> None:
        self.target = target
        self._client = AsyncParameterClient(node, target)

    def ready(self) -> bool:
        """The target's parameter services are up (for the tyre node: its models are built)."""
        return self._client.services_are_ready()

    def set(self, values: Sequence[tuple[str, Any]], atomic: bool = False, timeout: float = 10.0) -> list[Any]:
        """SetParametersResult per parameter, in the given order (one validation each); `atomic`:
        all or nothing, one result."""
        params = [Parameter(name, value=value) for name, value in values]
        if atomic:
            return [self._wait(self._client.set_parameters_atomically(params), timeout).result]
        return list(self._wait(self._client.set_parameters(params), timeout).results)

    def get(self, names: Sequence[str], timeout: float = 10.0) -> dict[str, Any]:
        response = self._wait(self._client.get_parameters(list(names)), timeout)
        return {n: parameter_value_to_python(v) for n, v in zip(names, response.values, strict=True)}

    def _wait(self, future: Any, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        if not self._client.wait_for_services(timeout_sec=timeout):
            future.cancel()
            raise TimeoutError(f"the parameter services of {self.target} are not available")
        while not future.done():
            if time.monotonic() > deadline:
                future.cancel()
                raise TimeoutError(f"{self.target} did not answer a parameter call within {timeout:g} s")
            time.sleep(0.002)
        return future.result()
