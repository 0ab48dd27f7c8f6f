"""The closed loop reaches the goal on the default car world: `density-planner demo` itself,
four node processes over DDS on localhost, bounded in time."""
from __future__ import annotations

import json
import signal
import subprocess
import sys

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
