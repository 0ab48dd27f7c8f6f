"""The demo in simulated time: at ``rate`` 4 every simulated second costs a quarter of the
wall time it costs at ``rate`` 1, and every message stamp is simulated time.

Both runs are the real closed loop (``density-planner demo``, nodes as processes, each run
on its own domain) with ``use_sim_time`` (the demo's default), recorded to MCAP and read
back with mcap-ros2-support (an independent reader). Over the execution (first
``executing`` event to ``goal_reached``): simulated seconds (the events' stamps) per wall
second (their log times) are the rate. Every header stamp of every recorded topic lies on
the recorded /clock (never ahead of the clock at the message's arrival, give or take the
recorder's order of taking topics, never before the
simulator's start), the streams are monotone, and at rate 4 the stamps run away from the
wall clock. Every nav_msgs/Path (safe_path, reference_path) is its trajectory's states with its
stamp and frame.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
reader_mod = pytest.importorskip("mcap_ros2.reader")

from density_planner_msgs.msg import SimEvent  # noqa: E402
from density_planner_ros.demo.closed_loop import run_demo  # noqa: E402

BASE = int(os.environ.get("DENSITY_SIM_TIME_DEMO_DOMAIN", "138"))
#: the recorder takes each topic's messages in its own order: a message may be logged up to
#: this long (wall) before the /clock message that was current when it was stamped
ARRIVAL_ORDER_S = 0.1


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _read(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log time ns, decoded message)] in log-time order."""
    out: dict[str, list[tuple[int, object]]] = {}
    with open(bag, "rb") as fh:
        for m in reader_mod.read_ros2_messages(fh):
            out.setdefault(m.channel.topic, []).append((m.log_time_ns, m.ros_msg))
    return {t: sorted(v, key=lambda x: x[0]) for t, v in out.items()}


def _stamps(msg) -> list[int]:
    """Every header stamp a message carries (TFMessage: one per transform)."""
    if hasattr(msg, "transforms"):
        return [_ns(t.header.stamp) for t in msg.transforms]
    if hasattr(msg, "header"):
        return [_ns(msg.header.stamp)]
    return []


def _run(rate: float, tmp: Path, domain: int) -> tuple[dict, dict]:
    bag = tmp / f"rate{rate:g}.mcap"
    code, summary = run_demo("car", domain_id=domain, rate=rate, bag=bag, quiet=True,
                             png=tmp / f"rate{rate:g}.png", log_dir=tmp / f"logs{rate:g}",
                             timeout=180.0)
    assert code == 0 and summary["goal_reached"], summary
    assert summary["every_executed_plan_verified"], summary
    return summary, _read(bag)


def _execution(topics: dict) -> tuple[float, float]:
    """(simulated s, wall s) from the first executing event to goal_reached."""
    events = topics["/sim_events"]
    first = next((t, m) for t, m in events if m.event == SimEvent.EXECUTING)
    goal = next((t, m) for t, m in events if m.event == SimEvent.GOAL_REACHED)
    return ((_ns(goal[1].header.stamp) - _ns(first[1].header.stamp)) * 1e-9,
            (goal[0] - first[0]) * 1e-9)


def _check_stamps(topics: dict, rate: float) -> None:
    clock = [(t, _ns(m.clock)) for t, m in topics["/clock"]]
    assert [c for _, c in clock] == sorted(c for _, c in clock), "/clock went back"
    first_clock = clock[0][1]
    # simulated time starts with the simulator: its latched /scenario has the first stamp
    # (the recorder may join the /clock stream a little later)
    start = _ns(topics["/scenario"][0][1].header.stamp)
    checked = 0
    for topic, msgs in topics.items():
        k = 0
        latest = []
        for log_time, msg in msgs:
            while k < len(clock) and clock[k][0] <= log_time + ARRIVAL_ORDER_S * 1e9:
                k += 1
            now = clock[k - 1][1] if k else first_clock
            for s in _stamps(msg):
                if s == 0:          # an unset stamp: none should be
                    raise AssertionError(f"{topic}: unstamped message")
                assert s >= start, f"{topic}: stamped before simulated time began"
                assert s <= now, \
                    f"{topic}: stamp {(s - now) * 1e-9:.3f} s ahead of /clock at its arrival"
                latest.append(s)
                checked += 1
        if topic in ("/odom", "/state_estimate", "/tf", "/sim_events"):
            assert latest == sorted(latest), f"{topic}: stamps not monotone"
    assert checked > 500
    odom = topics["/odom"]
    (t0, m0), (t1, m1) = odom[len(odom) // 3], odom[-1]
    slope = (_ns(m1.header.stamp) - _ns(m0.header.stamp)) / (t1 - t0)
    assert slope == pytest.approx(rate, rel=0.2), slope            # not the wall clock


def _check_paths(topics: dict) -> None:
    """Every nav_msgs/Path is its trajectory's states: same stamp, frame and positions."""
    for path_topic, traj_topic in (("/safe_path", "/safe_trajectory"),
                                   ("/reference_path", "/reference_trajectory")):
        trajs = {_ns(m.header.stamp): m for _, m in topics[traj_topic]}
        assert len(topics[path_topic]) == len(topics[traj_topic]) > 0
        for _, path in topics[path_topic]:
            traj = trajs[_ns(path.header.stamp)]
            assert path.header.frame_id == traj.header.frame_id == "map"
            xy = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
            n = traj.state_dim
            assert xy == [(traj.states[i], traj.states[i + 1])
                          for i in range(0, len(traj.states), n)]
            assert all(_ns(p.header.stamp) == _ns(path.header.stamp) for p in path.poses)


def test_rate_four_takes_a_quarter_of_the_wall_time_per_simulated_second(tmp_path):
    s1, bag1 = _run(1.0, tmp_path, BASE)
    s4, bag4 = _run(4.0, tmp_path, BASE + 1)
    sim1, wall1 = _execution(bag1)
    sim4, wall4 = _execution(bag4)
    print(f"rate 1: {sim1:.2f} s simulated in {wall1:.2f} s wall; rate 4: {sim4:.2f} s "
          f"simulated in {wall4:.2f} s wall")
    assert sim1 / wall1 == pytest.approx(1.0, rel=0.15)
    assert sim4 / wall4 == pytest.approx(4.0, rel=0.15)
    # wall time per simulated second at rate 4 is a quarter of rate 1's
    assert (wall4 / sim4) / (wall1 / sim1) == pytest.approx(0.25, rel=0.2)
    for topics, rate in ((bag1, 1.0), (bag4, 4.0)):
        assert {"/clock", "/tf", "/tf_static", "/odom", "/safe_path"} <= set(topics)
        _check_stamps(topics, rate)
        _check_paths(topics)
    assert s4["sim_time_s"] > 0 and s1["sim_time_s"] > 0
