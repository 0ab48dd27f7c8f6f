"""The stand-ins' graph daemon (cli/ros2/graph_daemon.py) over real DDS and real processes:
a call after the first is served by the daemon the first one started and prints what a call in its
own process prints; a caller that hangs up ends its command in the daemon; a killed daemon
is replaced, ``daemon stop`` ends one, an idle one ends by itself, and two domains never
share one.

The graph: a talker process (rclpy, std_msgs/String on /daemon_chatter at 20 Hz) on a
domain of the run's pool. Every daemon lives in this test process's own directory
(test/conftest.py sets DENSITY_PLANNER_DAEMON_DIR and stops them at the end).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from density_planner_ros.graph.processes import ros_env, signal_masks  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "density_planner_ros.cli"]
TALKER = """
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("daemon_talker")
pub = node.create_publisher(String, "/daemon_chatter", 10)
count = [0]
def tick():
    count[0] += 1
    pub.publish(String(data=f"hello {count[0]}"))
node.create_timer(0.05, tick)
rclpy.spin(node)
"""


def cli(domain: int, args: list[str], timeout: float = 120.0,
        **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + args, capture_output=True, text=True, timeout=timeout,
                          env={**ros_env(domain), **env}, cwd=ROOT)


def ok(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 0 and "Traceback" not in res.stderr, (res.returncode, res.stderr)
    return res.stdout


def until(predicate, deadline_s: float = 90.0, what: str = "") -> None:
    deadline = time.monotonic() + deadline_s
    while not predicate():
        assert time.monotonic() < deadline, f"not within {deadline_s} s: {what}"
        time.sleep(0.2)


def status(domain: int, **env: str) -> dict[str, str] | None:
    """The daemon's pid and call count from ``daemon status``, None if none runs."""
    out = ok(cli(domain, ["daemon", "status"], **env))
    if "not running" in out:
        return None
    pid = out.split("(pid ")[1].split(",")[0]
    served = out.split(" s, ")[1].split(" calls")[0]
    return {"pid": pid, "served": served}


def alive(pid: str) -> bool:
    """The process runs (a zombie waiting for its parent counts as ended)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.fixture(scope="module")
def talker(ros_domains):
    with ros_domains.lease() as domain:
        proc = subprocess.Popen([sys.executable, "-c", TALKER], env=ros_env(domain),
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            yield domain
        finally:
            cli(domain, ["daemon", "stop"])
            proc.terminate()
            proc.wait(timeout=30)


def listed(domain: int, args: list[str], want: str, deadline_s: float = 90.0) -> str:
    """A listing, repeated until it shows ``want`` (discovery on a loaded machine)."""
    deadline = time.monotonic() + deadline_s
    while True:
        out = ok(cli(domain, args))
        if want in out:
            return out
        assert time.monotonic() < deadline, f"{want} not in {args} within {deadline_s} s"
        time.sleep(0.2)


def running(domain: int) -> dict[str, str]:
    """The daemon's status once it listens (the first call starts it in the background)."""
    until(lambda: status(domain) is not None, 60, "the daemon listens")
    return status(domain)


def test_a_second_call_is_served_by_the_daemon_and_prints_what_its_own_process_prints(talker):
    cli(talker, ["daemon", "stop"])
    # the first call runs in its own process and starts the daemon for the next ones
    listed(talker, ["node", "list"], "/daemon_talker")
    first = running(talker)
    assert alive(first["pid"])
    by_daemon = listed(talker, ["topic", "list", "-t"], "/daemon_chatter")
    alone = listed(talker, ["topic", "list", "-t", "--no-daemon"], "/daemon_chatter")
    assert by_daemon == alone and "/daemon_chatter [std_msgs/msg/String]" in by_daemon
    echo = ok(cli(talker, ["topic", "echo", "--once", "/daemon_chatter", "--timeout", "60"]))
    assert echo.startswith("data: hello ") and echo.rstrip().endswith("---"), echo
    info = ok(cli(talker, ["topic", "info", "/daemon_chatter"]))
    assert info.splitlines()[:2] == ["Type: std_msgs/msg/String", "Publisher count: 1"]
    later = status(talker)
    assert later["pid"] == first["pid"] and int(later["served"]) >= int(first["served"]) + 4
    # errors come back as the command's own: one line on stderr, its exit status
    res = cli(talker, ["topic", "info", "/not_there", "--timeout", "1"])
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "unknown topic /not_there" in res.stderr


def test_a_caller_that_hangs_up_ends_its_command_in_the_daemon(talker):
    listed(talker, ["node", "list"], "/daemon_talker")
    running(talker)
    proc = subprocess.Popen(CLI + ["topic", "echo", "/daemon_chatter"], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=ros_env(talker), cwd=ROOT)
    try:
        assert proc.stdout.readline().startswith("data: hello "), proc.stderr.read()
        # the rest of its output is read as it comes, as a terminal would: a pipe left
        # full would hold the caller in its last write, not in the daemon
        errors: list[str] = []
        threading.Thread(target=proc.stdout.read, daemon=True).start()
        threading.Thread(target=lambda: errors.extend(proc.stderr), daemon=True).start()
        hidden = listed(talker, ["node", "list", "-a"], "/_density_planner_echo_")
        assert "/_density_planner_echo_" in hidden
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the caller ignored SIGINT for 60 s; its signal masks: "
                                 f"{signal_masks(proc.pid)}, this test process's: "
                                 f"{signal_masks(os.getpid())}; the daemon: {status(talker)}; "
                                 f"its stderr: {''.join(errors)[-2000:]!r}")
        assert code == 0
    finally:
        proc.kill()
    # the daemon's echo node is gone with its caller
    until(lambda: "_density_planner_echo_" not in ok(cli(talker, ["node", "list", "-a"])),
          30, "the echo node leaves the graph")
    assert status(talker) is not None


def test_a_killed_daemon_is_replaced_and_stop_ends_it(talker):
    listed(talker, ["node", "list"], "/daemon_talker")
    old = running(talker)["pid"]
    os.kill(int(old), signal.SIGKILL)
    until(lambda: not alive(old), 30, "the killed daemon is gone")
    # its socket file is still there; the next call answers and starts a new daemon
    listed(talker, ["node", "list"], "/daemon_talker")
    new = running(talker)["pid"]
    assert new != old and alive(new)
    assert "has been stopped" in ok(cli(talker, ["daemon", "stop"]))
    until(lambda: not alive(new), 30, "the stopped daemon ends")
    assert status(talker) is None


def test_an_idle_daemon_ends_by_itself_and_each_domain_has_its_own(talker, ros_domains):
    short = {"DENSITY_PLANNER_DAEMON_TIMEOUT": "2"}
    cli(talker, ["daemon", "stop"])
    assert "is running" in ok(cli(talker, ["daemon", "start"], **short))
    mine = status(talker, **short)["pid"]
    with ros_domains.lease() as other:
        assert "is running" in ok(cli(other, ["daemon", "start"], **short))
        theirs = status(other, **short)["pid"]
        assert theirs != mine
        until(lambda: not alive(mine) and not alive(theirs), 60, "idle daemons end")
    assert status(talker) is None
