"""`density-planner demo --map office` over DDS: the simulator on the office occupancy map,
the path monitor checking the grid planner's nav_msgs/Path against the grid, the navigator
repairing the path the monitor calls unsafe."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")


def test_office_demo_repairs_through_the_doorway_and_reaches_the_goal(domain_id, tmp_path):
    png = tmp_path / "office.png"
    cmd = [sys.executable, "-m", "density_planner_ros.cli", "demo", "--map", "office",
           "--timeout", "240", "--domain-id", str(domain_id), "--png", str(png),
           "--log-dir", str(tmp_path / "logs"), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=320)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no JSON summary (exit {out.returncode}):\n{out.stderr[-3000:]}"
    s = json.loads(lines[-1])
    assert out.returncode == 0, s
    assert s["outcome"] == "goal_reached" and not s["collision"]
    assert s["final_goal_distance_m"] <= s["goal_tolerance"] + 1e-9
    assert s["every_executed_plan_certified"] and s["min_clearance_m"] > 0
    # the shortest path cuts the first doorway's jamb while the start-up uncertainty is
    # wide: the monitor says unsafe, the navigator's clearance cost repairs it
    assert s["repaired_holds"] >= 1
    # (a round before the monitor had its first estimate ends without a verdict and is
    # tried again: the first round that executed is the one that repaired)
    first = next(h for h in s["per_hold"] if h["feasible"])
    assert first["paths"] >= 2
    assert first["first_risk_upper"] > 1e-4 >= first["executed_risk_upper"], first
    assert all(code == 0 for code in s["exit_codes"].values()), s["exit_codes"]
    assert png.is_file() and png.stat().st_size > 10_000
