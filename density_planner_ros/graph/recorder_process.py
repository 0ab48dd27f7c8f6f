"""Start and stop the ``mcap_recorder`` node as a subprocess (for the demo bring-up, tests).

    rec = start_recorder("bags/car_demo.mcap", env=ros_env(domain_id), log="rec.log")
    rec.wait_subscribed(["/scenario", "/odom"], timeout=10)   # optional
    ...                                                       # run the system
    rec.stop()                                                # SIGINT: the file is closed

The process runs in its own session (process group), so :meth:`RecorderProcess.stop` and
:meth:`RecorderProcess.kill` reach it and nothing else.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Mapping, Sequence

from density_planner_ros.graph.processes import namespace_arguments


class RecorderProcess(subprocess.Popen):
    """A running recorder: ``path`` (the .mcap), ``log`` (its stdout+stderr)."""

    path: Path
    log: Path | None

    def log_text(self) -> str:
        try:
            return self.log.read_text(errors="replace") if self.log else ""
        except OSError:
            return ""

    def wait_subscribed(self, topics: Sequence[str], timeout: float = 10.0) -> bool:
        """Wait until the recorder has subscribed every topic in ``topics`` (needs ``log``)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            text = self.log_text()
            if all(f"subscribed {t} (" in text for t in topics):
                return True
            if self.poll() is not None:
                return False
            time.sleep(0.05)
        return False

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT (the recorder closes the file), then SIGTERM, then SIGKILL; the exit code."""
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0)):
            if self.poll() is not None:
                break
            try:
                os.killpg(self.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        return self.poll()

    def kill_hard(self) -> None:
        """SIGKILL the process group (what a crash looks like)."""
        try:
            os.killpg(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.wait(5.0)


def recorder_command(path: str | Path, topics: Sequence[str] | None = None,
                     all_topics: bool = False, compression: str = "zstd",
                     flush_interval: float = 1.0, chunk_size: int | None = None,
                     namespace: str = "") -> list[str]:
    """The recorder's command line; in ``namespace`` it records that robot's topics (the
    relative names resolve there; the bag holds /r1/scenario, ...)."""
    cmd = [sys.executable, "-m", "density_planner_ros.nodes.mcap_recorder", "-o", str(path),
           "--compression", compression, "--flush-interval", repr(float(flush_interval))]
    if chunk_size is not None:
        cmd += ["--chunk-size", str(int(chunk_size))]
    if all_topics:
        cmd.append("--all")
    cmd += list(topics or [])
    ros_args = namespace_arguments(namespace)
    return cmd + (["--ros-args", *ros_args] if ros_args else [])


def start_recorder(path: str | Path, topics: Sequence[str] | None = None,
                   env: Mapping[str, str] | None = None, *, all_topics: bool = False,
                   log: str | Path | IO[bytes] | None = None, compression: str = "zstd",
                   flush_interval: float = 1.0, chunk_size: int | None = None,
                   overwrite: bool = False) -> RecorderProcess:
    """Start ``mcap_recorder`` writing ``path`` (default topics: the package's graph).

    ``env`` is the child's environment (give it the run's ``ROS_DOMAIN_ID`` and
    ``ROS_AUTOMATIC_DISCOVERY_RANGE``); ``log`` a file for its output (default: discarded).
    ``overwrite`` removes an existing ``path`` first (the recorder never overwrites).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        if not overwrite:
            raise FileExistsError(f"{path} exists")
        path.unlink()
    cmd = recorder_command(path, topics, all_topics, compression, flush_interval, chunk_size)
    log_path: Path | None = None
    if log is None:
        out: int | IO[bytes] = subprocess.DEVNULL
        fh = None
    elif isinstance(log, (str, Path)):
        log_path = Path(log)
        log_path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(log_path, "wb")
        out = fh
    else:
        fh, out = None, log
    child_env = dict(os.environ if env is None else env)
    child_env.setdefault("PYTHONUNBUFFERED", "1")
    try:
        proc = RecorderProcess(cmd, stdout=out, stderr=subprocess.STDOUT,
                               stdin=subprocess.DEVNULL, env=child_env, start_new_session=True)
    finally:
        if fh is not None:
            fh.close()
    proc.path = path
    proc.log = log_path
    return proc
