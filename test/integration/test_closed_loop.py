"""The closed loop reaches the goal on the default car world: `density-planner demo` itself,
four node processes over DDS on localhost, bounded in time."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def test_demo_reaches_the_goal_safely_on_the_default_car_world(domain_id, tmp_path):
    png = tmp_path / "demo.png"
    cmd = [sys.executable, "-m", "density_planner_ros.cli", "demo", "--system", "car",
           "--timeout", "240", "--domain-id", str(domain_id), "--png", str(png),
           "--log-dir", str(tmp_path / "logs"), "--bag", str(tmp_path / "run.mcap"), "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=320)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)          # the demo stops its nodes on SIGINT
        out, err = proc.communicate(timeout=30)
        pytest.fail(f"demo did not finish in time:\n{err[-3000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, f"no JSON summary (exit {proc.returncode}):\n{out[-2000:]}\n{err[-3000:]}"
    s = json.loads(lines[-1])
    assert proc.returncode == 0, ({k: s.get(k) for k in (
        "outcome", "collision", "unverified_executed", "stops_after_start")}, err[-3000:])
    assert s["goal_reached"] and not s["collision"]
    assert s["final_goal_distance_m"] <= s["goal_tolerance"] + 1e-9
    assert s["every_executed_plan_verified"] and s["executed_plans"] >= 2   # receding horizon
    # real time: every segment boundary was crossed with the next plan already verified
    # (prepared on the move from the segment-start estimate), never a stop after the start
    assert s["segment_boundaries"] >= 5
    assert s["continued_on_move"] >= s["segment_boundaries"] and s["stops_after_start"] == 0, s
    assert s["min_lead_time_s"] > 0.2
    for plan in s["per_plan"]:
        assert plan["safe"] and plan["total_risk"] <= 1e-4, plan
    assert s["min_clearance_m"] > 0 and s["path_length_m"] > 5.0
    # the default world exercises the checker: the first NLP plan passes the first disc while
    # the start-up uncertainty is wide, its bound exceeds the threshold, Algorithm 1 repairs
    # it, and the repaired plan is the one executed
    assert s["repaired_plans"] >= 1, s["per_plan"]
    rep = s["repairs"][0]
    assert rep["risk_upper_before"] > rep["threshold"] >= rep["total_risk_upper"], rep
    assert rep["unsafe_segment_before"] >= 0 and rep["perturbed"] and rep["executed"], rep
    assert all(code == 0 for code in s["exit_codes"].values()), s["exit_codes"]  # clean SIGINT
    assert png.is_file() and png.stat().st_size > 10_000
    # the run was recorded: a complete MCAP holding the verified plans the simulator executed
    from density_planner_ros.bag.reader import BagReader
    info = BagReader(tmp_path / "run.mcap").info()
    assert info["complete"] and info["profile"] == "ros2"
    assert info["topics"]["/safe_trajectory"]["count"] >= s["executed_plans"]


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _running(pid: int) -> bool:
    """Whether ``pid`` is a process that has not ended (a zombie has)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_a_demo_ended_by_sigterm_stops_every_node_it_started(domain_id, tmp_path):
    """`kill` or `timeout` (SIGTERM) ends the demo as Ctrl-C does: its nodes, each in a
    session of its own, are stopped before it exits, and its summary says so."""
    cmd = [sys.executable, "-m", "density_planner_ros.cli", "demo", "--system", "car",
           "--timeout", "240", "--domain-id", str(domain_id), "--bag", "none",
           "--png", str(tmp_path / "demo.png"), "--log-dir", str(tmp_path / "logs"),
           "--json", "--quiet"]
    manager_log = tmp_path / "logs" / "lifecycle_manager.log"
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # the run is under way: its nodes brought up, the demo watching them
        nodes: list[int] = []
        deadline = time.monotonic() + 180
        while proc.poll() is None and time.monotonic() < deadline and not (
                manager_log.is_file() and "managed nodes active" in manager_log.read_text(
                    errors="replace")):
            time.sleep(0.2)
        nodes = _children(proc.pid)          # the four nodes and the lifecycle manager
        assert len(nodes) == 5 and proc.poll() is None, (nodes, proc.poll())
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            out, err = proc.communicate()
        left = [pid for pid in nodes if _running(pid)]
        for pid in left:                   # a failed run leaves no process behind
            os.killpg(pid, signal.SIGKILL)
    assert not left, err[-3000:]
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, err[-3000:]
    summary = json.loads(lines[-1])
    assert summary["outcome"] == "interrupted" and not summary["goal_reached"], summary
    assert proc.returncode == 1
    assert all(code is not None for code in summary["exit_codes"].values()), summary
