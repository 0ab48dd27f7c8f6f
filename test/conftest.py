"""Shared fixtures. Every test process stays on localhost for DDS discovery, and every
ROS domain a test uses comes from one :class:`ros_domains.DomainPool` for the run: checked
free of other processes' participants and locked against other runs (test/ros_domains.py).

The helper modules beside the tests (ros_probe.py, ros_domains.py, reliability/*_support.py)
are importable by name: pytest.ini puts their folders on the path."""
from __future__ import annotations

import os
import tempfile
from typing import Iterator

import numpy as np
import pytest

from density_planner_ros.cli.ros2 import graph_daemon
from density_planner_ros.core.model.config import load_system_config
from ros_domains import DomainPool, candidates_from_env

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# the stand-ins' graph daemons of this test process live in a directory of its own (never a
# developer's daemon answering a test, never a test's daemon left running after the run)
os.environ["DENSITY_PLANNER_DAEMON_DIR"] = tempfile.mkdtemp(prefix="density_planner_daemons_")


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Stop the graph daemons the stand-ins of this test process started."""
    graph_daemon.stop_all()


#: the tests that run the closed loop in real time (every node, for tens of seconds, with
#: deadlines on what happens when): under pytest-xdist they run one after another on one
#: worker, never two at once (``make test``: ``--dist loadgroup``)
CLOSED_LOOP = {"test_closed_loop.py", "test_diagnostics.py", "test_faults.py", "test_load.py",
               "test_namespaces.py", "test_office_demo.py", "test_sim_time_demo.py",
               "test_unsafe_reference.py"}


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """pytest-xdist groups: the closed-loop files together, every other file its own (so a
    file's module-scoped node processes start once). First among the hooks: xdist's own
    hook reads the group markers into the node ids, so they must be there before it runs
    (without tryfirst two closed-loop files ran at once, one on each worker)."""
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("closed_loop" if name in CLOSED_LOOP
                                                else item.nodeid.split("::")[0]))


@pytest.fixture(scope="session")
def ros_domains() -> Iterator[DomainPool]:
    """The run's lender of ROS domain ids; a module-scoped rig takes its own with
    ``ros_domains.lease()``."""
    pool = DomainPool(candidates_from_env())
    try:
        yield pool
    finally:
        pool.close()


@pytest.fixture(scope="session", autouse=True)
def session_domain(ros_domains: DomainPool) -> Iterator[int]:
    """A domain of this run as ROS_DOMAIN_ID, for whatever takes the default (an rclpy
    context without domain_id, a process started with this environment)."""
    with ros_domains.lease() as domain:
        previous = os.environ.get("ROS_DOMAIN_ID")
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        try:
            yield domain
        finally:
            if previous is None:
                os.environ.pop("ROS_DOMAIN_ID", None)
            else:
                os.environ["ROS_DOMAIN_ID"] = previous


@pytest.fixture
def domain_id(ros_domains: DomainPool) -> Iterator[int]:
    """A ROS domain of this test's own (free when the test starts, given back after)."""
    with ros_domains.lease() as domain:
        yield domain


@pytest.fixture(scope="session", params=["car", "hovercraft"])
def system_name(request) -> str:
    return request.param


@pytest.fixture(scope="session")
def car_config():
    return load_system_config("car")


@pytest.fixture(scope="session")
def hover_config():
    return load_system_config("hovercraft")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
