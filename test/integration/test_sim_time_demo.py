"""The demo in simulated time: every message stamp is simulated time.

The real closed loop (``density-planner demo``, nodes as processes, on the test's own
domain) at ``rate`` 4 with ``use_sim_time`` (the demo's default), recorded to MCAP and read
back with mcap-ros2-support (an independent reader). Every header stamp of every recorded
topic lies on the recorded /clock (never ahead of the clock at the message's arrival, give
or take the recorder's order of taking topics, never before the simulator's start), the
streams are monotone, the stamps run ahead of the wall clock, and every nav_msgs/Path
(safe_path, reference_path) is its trajectory's states with its stamp and frame.

That rate 4 costs a quarter of rate 1's wall time per simulated second is the simulator's
pacing arithmetic (``StepClock``, test/test_simulator_executive.py); how closely a machine
achieves it is a measurement, benchmarks/sim_time_rate.py, not a test (a loaded machine
falls behind).
"""
from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("rclpy")
reader_mod = pytest.importorskip("mcap_ros2.reader")

from density_planner_ros.demo.closed_loop import run_demo  # noqa: E402

RATE = 4.0
#: the recorder takes each topic's messages in its own order: a message may be logged up to
#: this long (wall) before the /clock message that was current when it was stamped (the
#: simulator publishes /clock first; with a demo running beside the suite the recorder took
#: a /clock message over 0.1 s after a /state_estimate stamped with it)
ARRIVAL_ORDER_S = 0.5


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
                             timeout=300.0)
    assert code == 0 and summary["goal_reached"], summary
    assert summary["every_executed_plan_verified"], summary
    return summary, _read(bag)


def _check_stamps(topics: dict) -> None:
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
    # at rate 4 the stamps run away from the wall clock (any rate above 1 would do: a
    # generous margin, not a measurement of the rate)
    log_time, last = topics["/odom"][-1]
    assert _ns(last.header.stamp) - log_time > 1_000_000_000, "/odom stamped on the wall clock"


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


def test_every_stamp_of_a_demo_at_rate_four_is_simulated_time(tmp_path, domain_id):
    summary, topics = _run(RATE, tmp_path, domain_id)
    assert {"/clock", "/tf", "/tf_static", "/odom", "/safe_path"} <= set(topics)
    _check_stamps(topics)
    _check_paths(topics)
    assert summary["sim_time_s"] > 0
