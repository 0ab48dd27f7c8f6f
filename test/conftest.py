"""Shared fixtures. Every test process stays on localhost for DDS discovery, and every
ROS domain a test uses comes from one :class:`ros_domains.DomainPool` for the run: checked
free of other processes' participants and locked against other runs (test/ros_domains.py).

The helper modules beside the tests (ros_probe.py, ros_domains.py, xdist_groups.py,
reliability/*_support.py)
are importable by name: pytest.ini puts their folders on the path."""
from __future__ import annotations

import os
import shutil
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
    """Stop the graph daemons the stand-ins of this test process started, and remove their
    directory (sockets, locks, logs)."""
    graph_daemon.stop_all()
    shutil.rmtree(os.environ["DENSITY_PLANNER_DAEMON_DIR"], ignore_errors=True)


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config: pytest.Config, log):
    """``--dist loadgroup``: a file per unit of work, the closed-loop files one unit, the
    longest first (test/xdist_groups.py)."""
    if config.getvalue("dist") == "loadgroup":
        from xdist_groups import FileGroupScheduling     # needs pytest-xdist
        return FileGroupScheduling(config, log)
    return None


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
