"""A node process ends after SIGINT even when its teardown does not: run_node's shutdown
watchdog (density_planner_ros/nodes/shutdown_watchdog.py) writes every thread's stack to
the log and exits with the node's code within its grace period.

Real processes, each a node built by ``run_node`` that blocks on its way out: in its
``close()`` (where a DDS entity's destruction can wait), and one that does not (it ends at
once). A callback blocked when SIGINT arrives ends on the KeyboardInterrupt rclpy raises
in it, so its spin ends and the teardown follows.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytest.importorskip("rclpy")

from density_planner_ros.graph.processes import ros_env  # noqa: E402
from density_planner_ros.nodes.shutdown_watchdog import SHUTDOWN_GRACE_S  # noqa: E402

NODE = textwrap.dedent('''
    import sys, threading
    from rclpy.node import Node
    from density_planner_ros.nodes.common import run_node

    BLOCK = sys.argv[1]

    class Stuck(Node):
        def __init__(self):
            super().__init__("stuck")
            self.create_timer(0.05, self.tick)
            self.ticks = 0

        def tick(self):
            self.ticks += 1
            if self.ticks == 2:
                print("ready", flush=True)
            if BLOCK == "callback" and self.ticks > 2:
                threading.Event().wait(600)      # SIGINT interrupts it (KeyboardInterrupt)

        def close(self):
            if BLOCK == "close":
                threading.Event().wait(600)      # a teardown that does not return

    sys.exit(run_node(Stuck, [sys.argv[0], "--ros-args"]))
''')


def _stop(block: str, tmp_path, domain_id: int) -> tuple[int, str, float]:
    """(exit code, stderr, seconds from SIGINT to exit) of the node blocking at ``block``."""
    script = tmp_path / "stuck.py"
    script.write_text(NODE)
    proc = subprocess.Popen([sys.executable, str(script), block], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ros_env(domain_id))
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        time.sleep(0.3)                         # the callback variant is blocking by now
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)   # generous: the grace is a few seconds
        return proc.returncode, err, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_node_whose_teardown_blocks_ends_within_its_grace_after_sigint(tmp_path,
                                                                         domain_id):
    code, err, took = _stop("close", tmp_path, domain_id)
    assert code == 0, err
    assert took >= SHUTDOWN_GRACE_S - 0.5, err  # it waited for the teardown first
    assert "[stuck] shutdown did not finish within" in err, err
    assert "in close" in err, err               # the stacks name where it stood


def test_a_node_blocked_in_a_callback_ends_at_once_on_sigint(tmp_path, domain_id):
    code, err, took = _stop("callback", tmp_path, domain_id)
    assert code == 0, err
    assert took < SHUTDOWN_GRACE_S, (took, err)     # no grace needed: the spin ended
    assert "shutdown did not finish" not in err, err
