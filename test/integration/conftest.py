"""Integration fixtures: nodes in separate processes over DDS on localhost.

Every test gets its own ROS domain (``domain_id``, test/conftest.py: checked free, from the
run's pool) and localhost-only discovery, and kills its processes in a ``finally``.
"""
from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from density_planner_ros.graph.processes import ProcessGroup  # noqa: E402
from ros_probe import Probe  # noqa: E402,F401  (test/ros_probe.py)


@pytest.fixture
def processes(domain_id, tmp_path):
    group = ProcessGroup(domain_id, tmp_path / "logs")
    try:
        yield group
    finally:
        codes = group.stop()
        # a node that needed SIGKILL did not shut down cleanly: say so in the test output
        print({p.name: codes[p.name] for p in group.procs})


@pytest.fixture
def probe(domain_id):
    p = Probe(domain_id)
    try:
        yield p
    finally:
        p.close()
