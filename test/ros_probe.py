"""The test-side rclpy node every ROS test uses: its own context on the test's domain,
localhost discovery, spun by hand (no thread), closed explicitly."""
from __future__ import annotations

import os
import time
from typing import Any, Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor


class Probe:
    """A test-side rclpy node in its own context on the test's domain."""

    def __init__(self, domain_id: int, name: str = "probe"):
        self.domain_id = domain_id      # where its nodes are: a test's commands run there too
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate: Callable[[], bool], timeout: float,
                   group: Any | None = None) -> bool:
        """Spin until ``predicate()``; with a ProcessGroup, fail as soon as a node dies."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            if predicate():
                return True
            if group is not None and group.dead():
                dead = group.dead()
                raise AssertionError("node died: " + "; ".join(
                    f"{p.name} exit {p.popen.returncode}:\n{p.tail()}" for p in dead))
        return predicate()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def has_service(self, name: str) -> bool:
        return any(n == name for n, _ in self.node.get_service_names_and_types())

    def call(self, client, request, timeout: float):
        assert client.wait_for_service(timeout_sec=timeout), f"{client.srv_name} not available"
        future = client.call_async(request)
        self.spin_until(future.done, timeout)
        assert future.done(), f"{client.srv_name} did not answer within {timeout} s"
        return future.result()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def one_line_error(res: Any, code: int, *keywords: str) -> str:
    """A finished command (subprocess.CompletedProcess) that exited ``code`` with one line
    on stderr holding every keyword and no traceback; returns the line."""
    lines = res.stderr.strip().splitlines()
    assert res.returncode == code, (res.returncode, res.stdout, res.stderr)
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for k in keywords:
        assert k in lines[0], (k, lines[0])
    return lines[0]
