"""How ``make test`` shares the test files between its two pytest-xdist workers
(``--dist loadgroup``, chosen in test/conftest.py): every file is one unit of work, on one
worker (its module-scoped fixtures, built workspaces and started node processes are made
once), the closed-loop files one unit together (never two closed loops at once), and the
longest units handed out first."""
from __future__ import annotations

from xdist.scheduler import LoadScopeScheduling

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
