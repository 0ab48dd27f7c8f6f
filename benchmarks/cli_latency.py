"""How long ``density-planner`` takes to answer, end to end, as a user runs it.

    python benchmarks/cli_latency.py [--runs 5] [--domain-id 32] [--skip-ros]

Each command is started as its own process (the venv's ``density-planner`` console
script, one BLAS/torch thread, localhost discovery on ``--domain-id``) and timed from
``fork`` to exit; the runs go round-robin over the commands, so a busy machine slows all
of them alike. Printed: per command its exit status, the median wall time with the
fastest and slowest run, and the median CPU time (user + system of the process and its
children: what the command costs, less sensitive to other jobs than the wall time).

* argument and path errors (``risk --scenario nonexistent``, a bad flag): answered before
  torch, rclpy or numpy is imported;
* ``risk --scenario config/scenarios/car_rare.yaml``: one two-segment estimate (the
  default estimator, 1,000 samples), dominated by ``import torch``;
* the ros2 stand-ins against a running node: a ``risk_estimator`` process (unconfigured:
  a managed node with parameters and lifecycle services) and its ``/diagnostics``, served
  by the graph daemon (cli/ros2/graph_daemon.py; the first call that starts it is a row of
  its own: the daemon is stopped before each of its runs), and two with ``--no-daemon``;
* the floors: ``python -c pass`` and ``python -c 'import rclpy'`` in the same interpreter.

Timings taken while other jobs use the CPU are provisional: compare the rows of one run.
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)

from density_planner_ros.graph.processes import (ProcessGroup, default_domain_id,  # noqa: E402
                                                 node_command, ros_env)

ROOT = Path(__file__).resolve().parents[1]
CLI = str(Path(sys.executable).with_name("density-planner"))
NODE = "/risk_estimator"

#: (label, command line) of the commands that need no graph
OFFLINE = (
    ("python -c pass", [sys.executable, "-c", "pass"]),
    ("risk --scenario nonexistent", [CLI, "risk", "--scenario", "nonexistent"]),
    ("risk --bogus (bad flag)", [CLI, "risk", "--scenario", "car_rare", "--bogus"]),
    ("risk --scenario car_rare.yaml", [CLI, "risk", "--scenario",
                                       "config/scenarios/car_rare.yaml"]),
)
#: ... and those that talk to the running node: served by the graph daemon (started by the
#: warm-up pass), the first call that starts it, and two in a process of their own
STOP_DAEMON = [CLI, "daemon", "stop"]
ONLINE = (
    ("python -c 'import rclpy'", [sys.executable, "-c", "import rclpy"]),
    ("node list", [CLI, "node", "list"]),
    ("topic list", [CLI, "topic", "list"]),
    ("topic info /diagnostics", [CLI, "topic", "info", "/diagnostics"]),
    ("param get", [CLI, "param", "get", NODE, "samples"]),
    ("lifecycle nodes", [CLI, "lifecycle", "nodes"]),
    ("lifecycle get", [CLI, "lifecycle", "get", NODE]),
    ("service call get_state", [CLI, "service", "call", f"{NODE}/get_state",
                                "lifecycle_msgs/srv/GetState"]),
    ("topic echo --once /diagnostics", [CLI, "topic", "echo", "--once", "/diagnostics"]),
    ("node list --no-daemon", [CLI, "node", "list", "--no-daemon"]),
    ("topic echo --once --no-daemon", [CLI, "topic", "echo", "--once", "/diagnostics",
                                       "--no-daemon"]),
)
#: ... and, after those (a daemon younger than ``--spin-time`` makes a listing wait), the
#: first call, which starts the daemon
FIRST_CALL = (
    ("node list (starts the daemon)", [CLI, "node", "list"], STOP_DAEMON),
    ("topic echo --once (starts the daemon)", [CLI, "topic", "echo", "--once",
                                               "/diagnostics"], STOP_DAEMON),
)


def timed(cmd: list[str], env: dict[str, str]) -> tuple[int, float, float]:
    """(exit status, wall [s], CPU [s]) of one run of ``cmd``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    code = subprocess.run(cmd, env=env, cwd=ROOT, stdin=subprocess.DEVNULL,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          timeout=120).returncode
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return code, wall, cpu


def measure(commands, runs: int, env: dict[str, str]) -> dict[str, list[tuple]]:
    """Every command ``runs`` times, round-robin (one warm-up pass first, not kept); a
    command's third element, if any, runs untimed before each of its runs."""
    out: dict[str, list[tuple]] = {c[0]: [] for c in commands}
    for k in range(runs + 1):
        for label, cmd, *before in commands:
            for prep in before:
                subprocess.run(prep, env=env, cwd=ROOT, capture_output=True, timeout=120)
            result = timed(cmd, env)
            if k > 0:
                out[label].append(result)
    return out


def table(results: dict[str, list[tuple]]) -> str:
    rows = ["| command | exit | wall median [s] | wall min .. max [s] | CPU median [s] |",
            "|---|---|---|---|---|"]
    for label, runs in results.items():
        codes = sorted({r[0] for r in runs})
        walls, cpus = [r[1] for r in runs], [r[2] for r in runs]
        rows.append(f"| `{label}` | {'/'.join(map(str, codes))} | "
                    f"{statistics.median(walls):.2f} | {min(walls):.2f} .. {max(walls):.2f} | "
                    f"{statistics.median(cpus):.2f} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=5, help="timed runs per command (default 5)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS domain of the node and the stand-ins (default: ROS_DOMAIN_ID, "
                        "else 1 + pid % 100)")
    p.add_argument("--skip-ros", action="store_true",
                   help="only the commands that need no running node")
    a = p.parse_args(argv)
    domain = default_domain_id() if a.domain_id is None else a.domain_id
    env = ros_env(domain)
    results = measure(OFFLINE, a.runs, env)
    if not a.skip_ros:
        logs = tempfile.mkdtemp(prefix="cli_latency_")      # the node's log, if it fails
        env["DENSITY_PLANNER_DAEMON_DIR"] = os.path.join(logs, "daemons")   # this run's own
        with ProcessGroup(domain, logs) as g:
            proc = g.start("risk_estimator", node_command("risk_estimator"))
            try:
                _wait_for(NODE, env, proc)
                results.update(measure(ONLINE, a.runs, env))
                results.update(measure(FIRST_CALL, a.runs, env))
            finally:
                subprocess.run([CLI, "daemon", "stop", "--all"], env=env, capture_output=True,
                               timeout=60)
    print(f"density-planner end to end, {a.runs} runs each (median; load average "
          f"{os.getloadavg()[0]:.1f} at the end)")
    print(table(results))
    return 0


def _wait_for(node: str, env: dict[str, str], proc) -> None:
    """Until ``node`` answers ``lifecycle get`` (its process has loaded and joined)."""
    deadline = time.monotonic() + 180.0
    while time.monotonic() < deadline:
        if not proc.alive():
            raise SystemExit(f"the {node} process died:\n{proc.tail()}")
        if subprocess.run([CLI, "lifecycle", "get", node, "--timeout", "5"], env=env,
                          cwd=ROOT, capture_output=True, timeout=60).returncode == 0:
            return
    raise SystemExit(f"{node} did not come up within 180 s:\n{proc.tail()}")


if __name__ == "__main__":
    raise SystemExit(main())
