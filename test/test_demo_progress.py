"""The demo's progress lines and failure diagnosis (demo/progress.py), fed what its monitor
would see, on a fake wall clock."""
from __future__ import annotations

from density_planner_ros.demo.progress import Progress


class Wall:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def rig(rate: float = 1.0) -> tuple[Progress, list[str], Wall]:
    lines: list[str] = []
    wall = Wall()
    return Progress(lines.append, wall, threshold=1e-4, rate=rate), lines, wall


def test_each_node_up_plan_hold_and_segment_is_one_line_as_it_happens():
    p, lines, wall = rig()
    started = {"simulator": 0.0, "replanner": 0.0}
    wall.t = 3.2
    p.on_nodes(["simulator", "demo_monitor"], started)
    assert lines == ["[   3.2 s] simulator up (3.2 s after its start)"]
    p.on_nodes(["simulator"], started)                 # said once
    p.on_event({"event": "holding", "hold_id": 1, "reason": "no plan", "executed_segments": 0})
    p.on_event({"event": "holding", "hold_id": 1, "reason": "no plan", "executed_segments": 0})
    p.on_status({"event": "plan", "plan_id": 7, "hold_id": 1, "perturbed": [2],
                 "initial_total_risk_upper": 3e-3, "total_risk_upper": 4e-5, "segments": 8,
                 "time_s": 2.5, "threshold": 1e-4})
    p.on_event({"event": "segment_start", "plan_id": 7, "index": 0, "verified_segments": 2,
                "executed_segments": 0})
    assert len(lines) == 4
    assert "hold 1: no plan" in lines[1]
    assert "plan 7 for hold 1: repaired segments [3] (bound before 0.003)" in lines[2]
    assert "risk bound 4e-05 <= 0.0001" in lines[2]
    assert "segment 1 (plan 7 segment 1/2 verified)" in lines[3]


def test_a_failed_run_is_diagnosed_from_what_was_measured():
    p, lines, wall = rig(rate=1.0)
    for k in range(11):                 # 10 wall s, 2 simulated s: 0.2x
        wall.t = float(k)
        p.on_clock(100.0 + 0.2 * k)
    for _ in range(5):
        p.on_check_time(1.8)
    p.on_status({"event": "infeasible", "hold_id": 1, "reason": "no safe perturbation",
                 "best_candidate_risk": 0.02, "total_risk_upper": 0.5})
    out = p.diagnosis("timeout", ["simulator"])
    text = "\n".join(out)
    assert "CPU overload: simulated time ran at 0.20x wall time" in text
    assert "a risk check takes 1.80 s" in text and "budget is 0.6 s" in text
    assert "lowest bound any candidate reached was 0.02" in text
    assert "never seen on the graph: simulator" in text


def test_a_dead_node_is_named_and_a_healthy_timeout_says_what_it_did():
    p, _, wall = rig()
    p.on_nodes(["replanner"], {"replanner": 0.0})
    assert p.diagnosis("crash: replanner exited with 1", ["replanner"]) == [
        "a node died (replanner exited with 1): its log tail is below; rerun with --log-dir "
        "to keep the logs"]
    p.on_status({"event": "plan", "plan_id": 1, "hold_id": 1, "total_risk_upper": 1e-5,
                 "segments": 4, "time_s": 1.0})
    (line,) = p.diagnosis("timeout", ["replanner"])
    assert line.startswith("timeout with 1 verified plans, 0 infeasible")


def test_a_silent_wait_says_within_four_seconds_what_the_run_waits_for():
    p, lines, wall = rig()
    started = {"simulator": 0.0, "replanner": 0.0}
    p.tick(list(started))
    assert lines == []                                  # nothing is up: nothing to say yet
    wall.t = 1.0
    p.on_nodes(["simulator"], started)
    wall.t = 4.9
    p.tick(list(started))
    assert len(lines) == 1                              # 3.9 s after the last line
    wall.t = 5.0
    p.tick(list(started))
    assert lines[-1] == "[   5.0 s] waiting: replanner not up yet"
    wall.t = 6.0
    p.on_nodes(["simulator", "replanner"], started)
    p.on_diagnostics("replanner", {"job": "hold 1", "job_running_s": "7.5"})
    p.on_diagnostics("risk_estimator", {"successes": "12"})
    wall.t = 9.9
    p.tick(list(started))
    assert len(lines) == 3
    wall.t = 10.0
    p.tick(list(started))
    assert lines[-1] == ("[  10.0 s] waiting: the replanner is planning hold 1 (7.5 s so far "
                         "on its clock) (12 risk checks answered)")
    wall.t = 19.9
    p.tick(list(started))
    assert len(lines) == 4                              # a waiting line repeats every 10 s
    wall.t = 20.0
    p.tick(list(started))
    assert len(lines) == 5
    p.on_status({"event": "plan", "plan_id": 7, "hold_id": 1, "total_risk_upper": 4e-5,
                 "segments": 8, "time_s": 14.0, "threshold": 1e-4})
    wall.t = 23.9                                       # 3.9 s after the plan's line
    p.tick(list(started))
    assert len(lines) == 6 and "plan 7 for hold 1" in lines[-1]


def test_a_waiting_line_names_a_slow_simulated_clock():
    p, lines, wall = rig()
    p.on_nodes(["simulator"], {"simulator": 0.0})
    for k in range(5):                  # 4 wall s, 1.2 simulated s: 0.3x
        wall.t = float(k)
        p.on_clock(0.3 * k)
    wall.t = 4.0
    p.tick(["simulator"])
    assert lines[-1].endswith("waiting: the next hold, plan or segment (simulated clock at "
                              "0.30x wall time)")
