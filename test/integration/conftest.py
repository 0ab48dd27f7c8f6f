"""Integration fixtures: nodes in separate processes over DDS on localhost.

Every test gets its own ROS domain (``DENSITY_TEST_DOMAIN_BASE`` + a counter, default
70..79) and localhost-only discovery, and kills its processes in a ``finally``.
"""
from __future__ import annotations

import itertools
import os
import time
from typing import Callable

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from density_planner_ros.bringup import ProcessGroup  # noqa: E402

_BASE = int(os.environ.get("DENSITY_TEST_DOMAIN_BASE", "70"))
_COUNTER = itertools.count()


@pytest.fixture
def domain_id() -> int:
    return _BASE + next(_COUNTER) % 10


@pytest.fixture
def processes(domain_id, tmp_path):
    group = ProcessGroup(domain_id, tmp_path / "logs")
    try:
        yield group
    finally:
        codes = group.stop()
        # a node that needed SIGKILL did not shut down cleanly: say so in the test output
        print({p.name: codes[p.name] for p in group.procs})


class Probe:
    """A test-side rclpy node in its own context on the test's domain."""

    def __init__(self, domain_id: int, name: str = "probe"):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate: Callable[[], bool], timeout: float,
                   group: ProcessGroup | None = None) -> bool:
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


@pytest.fixture
def probe(domain_id):
    p = Probe(domain_id)
    try:
        yield p
    finally:
        p.close()
