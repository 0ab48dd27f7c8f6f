"""How a node of the graph is started as a process, without rclpy and without ros2 launch.

``ros2 launch`` is not installable from PyPI on these machines (docs/design.md), so the demo,
the tests and the tools start every node as its own process (``python -m
density_planner_ros.nodes.<name>``, own process group, own ``ROS_DOMAIN_ID``, discovery on
localhost), with its parameter file ``config/nodes/<name>.yaml`` and ``-p`` overrides, in a
namespace if asked, and stop them with SIGINT, then SIGTERM, then SIGKILL.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

from density_planner_ros.graph.interfaces import INTERFACES, normalize_namespace
from density_planner_ros.resources import share_path

NODES = ("risk_estimator", "reference_planner", "replanner", "simulator")
#: the managed (lifecycle) nodes among them, brought up by nodes/lifecycle_manager.py
MANAGED = ("risk_estimator",)
#: the node that drives their transitions; every bring-up (demo, launch file) starts it
LIFECYCLE_MANAGER = "lifecycle_manager"


def ros_env(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment of a node process: own domain, localhost discovery, one BLAS thread."""
    env = dict(os.environ if base is None else base)
    env.update({"ROS_DOMAIN_ID": str(int(domain_id)), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                "PYTHONUNBUFFERED": "1"})
    return env


def _param_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return value if value else "''"
    return str(value)


def namespace_remappings(namespace: str = "") -> list[tuple[str, str]]:
    """The global names that follow a robot into its ``namespace`` (graph/interfaces.py's
    ``remap_in_namespace``: /tf, /tf_static, /clock, as Nav2 remaps TF); none at the root."""
    if not normalize_namespace(namespace):
        return []
    return [(i.name, i.name.lstrip("/")) for i in INTERFACES if i.remap_in_namespace]


def namespace_arguments(namespace: str = "") -> list[str]:
    """The ``--ros-args`` rules that put a node into ``namespace`` (empty: none): ``__ns``
    and :func:`namespace_remappings`."""
    ns = normalize_namespace(namespace)
    if not ns:
        return []
    out = ["-r", f"__ns:={ns}"]
    for old, new in namespace_remappings(ns):
        out += ["-r", f"{old}:={new}"]
    return out


#: log levels rcl accepts (--log-level)
LOG_LEVELS = ("debug", "info", "warn", "error", "fatal")


def launch_node_arguments(namespace: str, output: str, use_sim_time: str, log_level: str
                          ) -> tuple[dict[str, Any], bool]:
    """What every launch_ros ``Node`` of the launch files (launch/) gets from their common
    arguments: namespace, output, the TF / clock remappings into the namespace and the log
    level as keyword arguments, and ``use_sim_time`` as a bool. ValueError with one line
    for a value that is not true/false or not a log level."""
    sim_time = use_sim_time.strip().lower()
    if sim_time not in ("true", "false"):
        raise ValueError(f"use_sim_time must be true or false, got {sim_time!r}")
    level = log_level.strip().lower()
    if level not in LOG_LEVELS:
        raise ValueError(f"log_level must be one of {', '.join(LOG_LEVELS)}, got {level!r}")
    ns = namespace.strip().strip("/")
    return (dict(namespace=ns, output=output, emulate_tty=True,
                 remappings=namespace_remappings(ns), ros_arguments=["--log-level", level]),
            sim_time == "true")


def manager_command(namespace: str = "", managed: Sequence[str] = MANAGED,
                    use_sim_time: bool = False) -> list[str]:
    """The lifecycle manager's command line: it configures and activates ``managed``
    (``use_sim_time``: its stamps and check timer on /clock, like the nodes it manages)."""
    return node_command(LIFECYCLE_MANAGER, {"node_names": list(managed),
                                            "use_sim_time": bool(use_sim_time)},
                        namespace=namespace)


def node_command(name: str, overrides: Mapping[str, Any] | None = None,
                 params_file: str | Path | None = None, namespace: str = "") -> list[str]:
    """The command line of one node: its YAML (keys ``/**/<node>``: any namespace), then
    ``-p name:=value`` overrides, in ``namespace`` (:func:`namespace_arguments`)."""
    file = Path(params_file) if params_file else share_path("config", "nodes", f"{name}.yaml")
    cmd = [sys.executable, "-m", f"density_planner_ros.nodes.{name}", "--ros-args",
           "--params-file", str(file)]
    for key, value in (overrides or {}).items():
        cmd += ["-p", f"{key}:={_param_value(value)}"]
    return cmd + namespace_arguments(namespace)


@dataclass
class NodeProcess:
    name: str
    popen: subprocess.Popen
    log: Path

    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def note_signal_masks(self) -> None:
        """Append the process's signal masks (:func:`signal_masks`) to its log: why a node
        outlived SIGINT and SIGTERM."""
        try:
            masks = " ".join(f"{k}: {v}" for k, v in signal_masks(self.popen.pid).items())
            with open(self.log, "a") as out:
                out.write(f"[group] still running after SIGINT and SIGTERM: {masks}\n")
        except OSError:
            pass


def signal_masks(pid: int) -> dict[str, str]:
    """A process's pending, blocked, ignored and caught signal masks (/proc/PID/status)."""
    with open(f"/proc/{pid}/status") as fh:
        return {k: v.strip() for k, v in (line.split(":", 1) for line in fh)
                if k in ("SigPnd", "ShdPnd", "SigBlk", "SigIgn", "SigCgt")}


class ProcessGroup:
    """Node processes, each in its own session; stop() is safe to call twice."""

    def __init__(self, domain_id: int, log_dir: str | Path):
        self.domain_id = int(domain_id)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: list[NodeProcess] = []

    def start(self, name: str, cmd: Sequence[str]) -> NodeProcess:
        log = self.log_dir / f"{name}.log"
        fh = open(log, "wb")
        try:
            p = subprocess.Popen(list(cmd), stdout=fh, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, env=ros_env(self.domain_id),
                                 start_new_session=True)
        finally:
            fh.close()
        proc = NodeProcess(name, p, log)
        self.procs.append(proc)
        return proc

    def dead(self) -> list[NodeProcess]:
        return [p for p in self.procs if not p.alive()]

    def stop(self, grace: float = 10.0, term_grace: float = 5.0) -> dict[str, int | None]:
        """SIGINT every group, then SIGTERM, then SIGKILL; returns the exit codes. The graces
        are for a loaded machine (a node's DDS teardown took over 8 s at a load of 12 on 2
        cores); an idle one exits in well under a second, and the wait ends when all have."""
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, term_grace),
                          (signal.SIGKILL, 2.0)):
            alive = [p for p in self.procs if p.alive()]
            if not alive:
                break
            if sig == signal.SIGKILL:   # why it did not end: its masks and stacks, in its log
                for p in alive:
                    p.note_signal_masks()
                    try:
                        os.kill(p.popen.pid, signal.SIGUSR1)   # run_node's faulthandler
                    except ProcessLookupError:
                        pass
                time.sleep(0.5)
            for p in alive:
                try:
                    os.killpg(p.popen.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(p.alive() for p in alive):
                time.sleep(0.05)
        for p in self.procs:  # reap the whole group even if the leader is gone
            try:
                os.killpg(p.popen.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        return {p.name: p.popen.poll() for p in self.procs}

    def __enter__(self) -> "ProcessGroup":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


#: the signals by which a program that owns a :class:`ProcessGroup` is asked to end besides
#: Ctrl-C: ``kill`` and ``timeout`` (SIGTERM), a closed terminal (SIGHUP)
TERMINATING = (signal.SIGTERM, signal.SIGHUP)


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """While a program's process group runs: the first SIGTERM or SIGHUP raises
    KeyboardInterrupt where the program is, as Ctrl-C does, and later ones are ignored
    until the block ends, so the group's ``stop`` (SIGINT, SIGTERM, SIGKILL with their
    graces) runs to its end. With their default action the program died at once and left
    its nodes, each in a session of its own, running on the domain. Signal handlers are the
    main thread's: elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, _frame: Any) -> None:
        for sig in TERMINATING:
            signal.signal(sig, signal.SIG_IGN)
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, interrupt) for sig in TERMINATING}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def default_domain_id() -> int:
    env = os.environ.get("ROS_DOMAIN_ID", "")
    if env.isdigit() and 0 <= int(env) <= 101:
        return int(env)
    return 1 + os.getpid() % 100
