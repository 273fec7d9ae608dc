"""The tyre node's parameters seen from another rclpy node (the demo's monitor, the test client):
rclpy's `AsyncParameterClient`, waited on with a timeout and answered as plain values. The one
parameter client of the package and its tools."""
from __future__ import annotations

import time
from typing import Any, Sequence

from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient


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
