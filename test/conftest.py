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
#: worker, never two at once (``make test``: ``--dist loadgroup``), while the other worker
#: takes the remaining files
CLOSED_LOOP = {"test_closed_loop.py", "test_diagnostics.py", "test_faults.py", "test_load.py",
               "test_namespaces.py", "test_office_demo.py", "test_sim_time_demo.py",
               "test_unsafe_reference.py"}
#: the files that take longest (a minute or more of one core each, measured with
#: ``--durations``), handed out first, longest first, so that none of them is left for the end
#: of the run while the other worker has nothing to do; every other file follows in
#: collection order
LONGEST_FIRST = ("test/test_algorithm1.py", "test/test_risk.py", "test/test_colcon.py",
                 "test/test_identification.py", "test/test_robots.py",
                 "test/test_risk_bounds.py", "test/test_wide_uncertainty.py",
                 "test/test_cli_graph_tools.py", "test/test_cli_ros_tools.py",
                 "test/test_path_monitor_core.py")


def xdist_group(nodeid: str) -> str:
    """The unit of work of a test under ``--dist loadgroup``: ``closed_loop`` for the files
    of :data:`CLOSED_LOOP`, otherwise its file (whose module-scoped fixtures, built nodes
    and started processes are then made once, on one worker)."""
    path = nodeid.split("::")[0]
    return "closed_loop" if path.rsplit("/", 1)[-1] in CLOSED_LOOP else path


try:
    from xdist.scheduler import LoadScopeScheduling
except ImportError:          # without pytest-xdist the suite runs in one process
    LoadScopeScheduling = None

if LoadScopeScheduling is not None:
    class FileGroupScheduling(LoadScopeScheduling):
        """``--dist loadgroup`` by :func:`xdist_group`. xdist's own loadgroup reads
        ``xdist_group`` marks by rewriting each item's node id, which pytest 9 ignores: every
        test then went to either worker on its own (a module's fixtures set up on both, two
        closed loops at once). This scheduler groups by node id instead, starts the closed
        loop and :data:`LONGEST_FIRST` before the rest, and gives a worker its next unit only
        when its last test is running (xdist's worker holds its last test back until it knows
        the next one), not two tests before the end of a long one."""

        def _split_scope(self, nodeid: str) -> str:
            return xdist_group(nodeid)

        def _assign_work_unit(self, node) -> None:
            # the first unit still waiting in the order closed loop, LONGEST_FIRST, the rest
            # (min keeps the collection order among equals)
            rank = {group: i for i, group in enumerate(("closed_loop", *LONGEST_FIRST))}
            first = min(self.workqueue, key=lambda group: rank.get(group, len(rank)))
            self.workqueue.move_to_end(first, last=False)
            super()._assign_work_unit(node)

        def _reschedule(self, node) -> None:
            # xdist's, with the next unit sent at one pending test instead of two
            if node.shutting_down:
                return
            if not self.workqueue:
                node.shutdown()
                return
            if self._pending_of(self.assigned_work[node]) <= 1:
                self._assign_work_unit(node)

    @pytest.hookimpl(optionalhook=True)
    def pytest_xdist_make_scheduler(config: pytest.Config, log) -> LoadScopeScheduling | None:
        """Our groups for ``--dist loadgroup`` (:class:`FileGroupScheduling`)."""
        if config.getvalue("dist") == "loadgroup":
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
