"""core.world.path_reference: a nav_msgs/Path-like list of poses as the car's reference.

Closed forms where they exist (a straight path's trapezoid or triangle speed profile, a
circle's curvature, stamps at constant speed), distances computed independently of the
module, and a seeded property over random smooth paths: whatever is returned is within
the control limits and within max_deviation of the path.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.world.path_reference import (PathReference, SpeedProfile,
                                                     reference_from_path)
from density_planner_ros.core.model.settings import settings_fields, settings_from_values
from density_planner_ros.core.model.systems import TrackingSystem

L = 50


def within_limits(config, controls: np.ndarray) -> bool:
    return bool(np.all(controls >= np.array(config.control_low))
                and np.all(controls <= np.array(config.control_high)))


def polyline_distance(points: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Distance of each point to the polyline, one polyline segment at a time (independent
    of the module's version)."""
    best = np.full(len(points), np.inf)
    for a, b in zip(xy[:-1], xy[1:]):
        ab = b - a
        t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(points - a - t[:, None] * ab).T))
    return best


def trapezoid_s(t: np.ndarray, length: float, v: float, a: float) -> np.ndarray:
    """Arc length at time t of the time-optimal profile from rest to rest (closed form)."""
    if length >= v * v / a:                      # trapezoid: reaches v
        t1, total = v / a, length / v + v / a
    else:                                        # triangle: peak sqrt(a length)
        t1 = math.sqrt(length / a)
        total, v = 2 * t1, a * t1
    t = np.clip(t, 0.0, total)
    accel = 0.5 * a * np.minimum(t, t1) ** 2
    cruise = v * np.clip(t - t1, 0.0, total - 2 * t1)
    tail = np.clip(t - (total - t1), 0.0, t1)
    decel = v * tail - 0.5 * a * tail ** 2
    return accel + cruise + decel


def check_returned(config, ref: PathReference, xy: np.ndarray, max_deviation: float) -> None:
    """What every returned reference must satisfy."""
    assert within_limits(config, ref.controls)
    assert np.array_equal(ref.states,
                          TrackingSystem(config).reference_rollout(ref.start, ref.controls,
                                                                   ref.steps_per_segment))
    d = polyline_distance(ref.states[:, :2], xy).max()
    assert d <= max_deviation
    assert d == pytest.approx(ref.max_deviation, abs=1e-9)
    assert np.hypot(*(ref.states[-1, :2] - xy[-1])) <= max_deviation
    n = len(ref.controls)
    assert ref.states.shape == (n * ref.steps_per_segment + 1, 3)
    assert np.allclose(ref.times, np.arange(n + 1) * ref.steps_per_segment * config.dt)


def tangent_poses(xy: np.ndarray) -> np.ndarray:
    """Poses along ``xy`` with each heading along the next chord (the last along the last)."""
    d = np.diff(xy, axis=0)
    th = np.arctan2(d[:, 1], d[:, 0])
    return np.c_[xy, np.r_[th, th[-1]]]


# ------------------------------------------------------------------------ straight paths
@pytest.mark.parametrize("length, angle", [(3.0, 0.0), (1.0, math.pi / 4), (0.2, -2.0)])
def test_straight_path_follows_the_closed_form_profile(car_config, length, angle):
    """Segment speeds are the closed-form trapezoid (3 m, 1 m: reaches the nominal speed)
    or triangle (0.2 m) profile from rest to rest, averaged over each segment."""
    prof = SpeedProfile()
    u = np.array([math.cos(angle), math.sin(angle)])
    xy = np.linspace(0.0, length, 31)[:, None] * u + np.array([1.0, -2.0])
    ref = reference_from_path(car_config, np.c_[xy, np.full(31, angle)], profile=prof)
    v, a = prof.nominal_speed, prof.max_acceleration
    total = length / v + v / a if length >= v * v / a else 2 * math.sqrt(length / a)
    n = math.ceil(total - 1e-9)
    assert len(ref.controls) == n
    s = trapezoid_s(np.arange(n + 1, dtype=float), length, v, a)
    assert np.allclose(ref.controls[:, 0], np.diff(s), atol=1e-3)
    assert np.allclose(ref.controls[:, 1], 0.0, atol=1e-12)
    assert ref.max_deviation < 1e-9
    assert ref.length == pytest.approx(length)
    assert not ref.timed
    assert np.allclose(ref.states[::L, :2], xy[0] + s[:, None] * u, atol=1e-3)
    check_returned(car_config, ref, xy, prof.max_deviation)


def test_summary_is_plain_data(car_config):
    x = np.linspace(0.0, 3.0, 31)
    ref = reference_from_path(car_config, np.c_[x, 0 * x, 0 * x])
    s = ref.summary()
    assert json.loads(json.dumps(s)) == s
    assert s["segments"] == 7 and s["duration"] == pytest.approx(7.0)
    assert s["length"] == pytest.approx(3.0) and s["timed"] is False
    assert s["max_speed"] == pytest.approx(0.5, abs=1e-3) and s["max_turn_rate"] == 0.0


def test_other_steps_per_segment(car_config):
    x = np.linspace(0.0, 2.0, 11)
    ref = reference_from_path(car_config, np.c_[x, 0 * x, 0 * x], steps_per_segment=25)
    assert ref.steps_per_segment == 25
    assert np.allclose(np.diff(ref.times), 0.5)
    check_returned(car_config, ref, np.c_[x, 0 * x], 0.1)


# ------------------------------------------------------------------------------- circles
def arc_poses(radius: float, sweep: float, n: int) -> np.ndarray:
    """Poses on a left-turning circle arc from the origin heading along +x."""
    a = np.linspace(0.0, sweep, n)
    return np.c_[radius * np.sin(a), radius - radius * np.cos(a), a]


@pytest.mark.parametrize("radius", [1.5, 0.3])
def test_circular_arc(car_config, radius):
    """omega / v is 1 / R on the interior segments; the speed is the nominal one on a wide
    arc and curvature-limited (turn_rate_fraction x omega_max x R) on a tight one; the
    rollout stays within max_deviation of the circle."""
    prof = SpeedProfile()
    poses = arc_poses(radius, math.pi, 90)
    ref = reference_from_path(car_config, poses, profile=prof)
    inner = ref.controls[1:-1]
    assert np.allclose(inner[:, 1] / inner[:, 0], 1.0 / radius, rtol=0.02)
    cruise = min(prof.nominal_speed,
                 prof.turn_rate_fraction * car_config.control_high[1] * radius)
    assert inner[:, 0].max() == pytest.approx(cruise, rel=0.02)
    to_circle = np.abs(np.hypot(ref.states[:, 0], ref.states[:, 1] - radius) - radius)
    assert to_circle.max() <= prof.max_deviation
    assert to_circle.max() < 0.01
    check_returned(car_config, ref, poses[:, :2], prof.max_deviation)


def test_right_turn_is_mirrored(car_config):
    left = arc_poses(1.0, math.pi / 2, 40)
    right = left * np.array([1.0, -1.0, -1.0])
    a = reference_from_path(car_config, left)
    b = reference_from_path(car_config, right)
    assert np.allclose(a.controls * np.array([1.0, -1.0]), b.controls, atol=1e-9)


# ------------------------------------------------------------------------------- corners
def test_sharp_corner_passes_within_limits_or_is_refused(car_config):
    poses = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [1.5, 1.5, math.pi / 2]])
    for max_dev in (0.1, 0.02):
        prof = SpeedProfile(max_deviation=max_dev)
        try:
            ref = reference_from_path(car_config, poses, profile=prof)
        except ConfigError as exc:
            assert "\n" not in str(exc) and str(exc)
        else:
            check_returned(car_config, ref, poses[:, :2], max_dev)


def test_rounded_corner_passes(car_config):
    """A 90 degree corner rounded by 6 chords of a 0.5 m radius arc: followed (slower in
    the turn), within the limits and max_deviation."""
    a = np.linspace(0.0, math.pi / 2, 7)
    arc = np.c_[1.0 + 0.5 * np.sin(a), 0.5 - 0.5 * np.cos(a), a]
    poses = np.r_[[[0.0, 0.0, 0.0]], arc, [[1.5, 1.5, math.pi / 2]]]
    ref = reference_from_path(car_config, poses)
    check_returned(car_config, ref, poses[:, :2], 0.1)
    assert ref.controls[:, 1].max() > 0.5           # it does turn
    assert ref.states[-1, 2] == pytest.approx(math.pi / 2, abs=0.3)


def test_stamped_corner_too_fast_is_refused(car_config):
    """3 m in 0.5 s: 6 m/s, beyond the 2 m/s limit; the reason names the limit."""
    poses = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [1.5, 1.5, math.pi / 2]])
    with pytest.raises(ConfigError) as info:
        reference_from_path(car_config, poses, stamps=[0.0, 0.25, 0.5])
    msg = str(info.value)
    assert "\n" not in msg and "speed limit 2 m/s" in msg and "6.00 m/s" in msg


def test_stamped_turn_too_sharp_names_the_turn_rate(car_config):
    """A circle of radius 1 at 1.5 m/s by its stamps needs 1.5 rad/s > 1 rad/s."""
    poses = arc_poses(1.0, math.pi, 60)
    with pytest.raises(ConfigError) as info:
        reference_from_path(car_config, poses, stamps=poses[:, 2] / 1.5)
    msg = str(info.value)
    assert "\n" not in msg and "omega" in msg and "limit 1 rad/s" in msg
    assert "stamps' timing" in msg


# ------------------------------------------------------------------------------- stamps
def test_stamps_at_constant_speed(car_config):
    """A path at 0.4 m/s by its stamps (starting at 1000 s: relative) gives v = 0.4 and
    boundary positions where the stamps put the path."""
    x = np.linspace(0.0, 4.0, 41)
    ref = reference_from_path(car_config, np.c_[x, 0 * x, 0 * x], stamps=1000.0 + x / 0.4)
    assert ref.timed
    assert len(ref.controls) == 10
    assert np.allclose(ref.controls[:, 0], 0.4, atol=1e-9)
    assert np.allclose(ref.states[::L, 0], 0.4 * np.arange(11), atol=1e-9)
    check_returned(car_config, ref, np.c_[x, 0 * x], 0.1)


def test_boundaries_follow_uneven_stamps(car_config):
    """2 m at 0.25 m/s, then 2 m at 1 m/s: each boundary is where the stamps say."""
    x = np.linspace(0.0, 4.0, 41)
    t = np.where(x <= 2.0, x / 0.25, 8.0 + (x - 2.0) / 1.0)
    ref = reference_from_path(car_config, np.c_[x, 0 * x, 0 * x], stamps=t)
    assert len(ref.controls) == 10
    expected = np.interp(np.arange(11.0), t, x)
    assert np.allclose(ref.states[::L, 0], expected, atol=1e-9)
    assert np.allclose(ref.controls[:, 0], np.diff(expected), atol=1e-9)


def test_stamped_arc(car_config):
    """A radius-1 arc at 0.5 m/s by its stamps: v ~ 0.5, omega ~ 0.5 inside."""
    poses = arc_poses(1.0, math.pi, 60)
    ref = reference_from_path(car_config, poses, stamps=poses[:, 2] / 0.5)
    assert np.allclose(ref.controls[1:-1], [0.5, 0.5], rtol=0.02)
    check_returned(car_config, ref, poses[:, :2], 0.1)


def test_consecutive_duplicates_are_merged(car_config):
    """Repeated positions are dropped, the last pose of a run kept (its heading, its
    stamp): the same reference as without them."""
    x = np.linspace(0.0, 2.0, 11)
    poses = np.c_[x, 0 * x, 0 * x]
    t = x / 0.5
    dup = np.r_[[[0.0, 0.0, 1.0]], poses[:6], poses[5:]]
    dup_t = np.r_[t[0] - 1.0, t[:6], t[5:]]          # equal stamps within a run are fine
    dup_t[6] -= 0.3
    a = reference_from_path(car_config, poses, stamps=t)
    b = reference_from_path(car_config, dup, stamps=dup_t)
    assert np.array_equal(a.controls, b.controls) and np.array_equal(a.states, b.states)
    c = reference_from_path(car_config, dup)
    d = reference_from_path(car_config, poses)
    assert np.array_equal(c.controls, d.controls) and c.start[2] == 0.0


# --------------------------------------------------------------------------- bad inputs
GOOD = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]


@pytest.mark.parametrize("poses, stamps, words", [
    ([], None, "empty"),
    ([[0.0, 0.0, 0.0]], None, "at least 2 poses"),
    ([[0.0, 0.0, 0.0], [1.0, math.nan, 0.0]], None, "pose 1 is not finite"),
    ([[0.0, 0.0, 0.0], [1.0, math.inf, 0.0]], None, "pose 1 is not finite"),
    ([[0.0, 0.0], [1.0, 0.0]], None, "shape (K, 3)"),
    ([0.0, 1.0, 2.0], None, "shape (K, 3)"),
    ([[[0.0, 0.0, 0.0]]], None, "shape (K, 3)"),
    ([[0.0, 0.0, 0.0], ["a", 0.0, 0.0]], None, "array of numbers"),
    ([[0.0, 0.0, 0.0], [1.0, 0.0]], None, "array of numbers"),
    ([[1.0, 2.0, 0.0], [1.0, 2.0, 1.0], [1.0, 2.0, 2.0]], None, "no length"),
    (GOOD, [0.0, math.nan], "stamp 1 is not finite"),
    (GOOD, [1.0, 0.5], "increase strictly"),
    (GOOD, [0.0, 0.0], "increase strictly"),
    (GOOD, [0.0, 1.0, 2.0], "one entry per pose"),
    (GOOD, [[0.0, 1.0]], "one entry per pose"),
    (GOOD, ["x", 1.0], "array of numbers"),
    ([[0.0, 0.0, math.pi], [1.0, 0.0, 0.0]], None, "180 degrees off"),
])
def test_bad_paths_are_refused_with_one_line(car_config, poses, stamps, words):
    with pytest.raises(ConfigError) as info:
        reference_from_path(car_config, poses, stamps)
    msg = str(info.value)
    assert "\n" not in msg and words in msg


def test_other_bad_arguments(car_config, hover_config):
    with pytest.raises(ConfigError, match="for planar robots.*hovercraft"):
        reference_from_path(hover_config, GOOD)
    for steps in (1, 0, 2.5, True):
        with pytest.raises(ConfigError, match="steps_per_segment"):
            reference_from_path(car_config, GOOD, steps_per_segment=steps)
    with pytest.raises(ConfigError, match="max_segments"):
        reference_from_path(car_config, GOOD, max_segments=0)
    with pytest.raises(ConfigError, match="profile must be a SpeedProfile"):
        reference_from_path(car_config, GOOD, profile={"nominal_speed": 1.0})
    with pytest.raises(ConfigError, match="speed limit 2 m/s"):
        reference_from_path(car_config, GOOD, profile=SpeedProfile(nominal_speed=3.0))
    x = np.linspace(0.0, 100.0, 101)
    with pytest.raises(ConfigError, match="max_segments"):
        reference_from_path(car_config, np.c_[x, 0 * x, 0 * x], max_segments=50)
    with pytest.raises(ConfigError, match="max_segments"):
        reference_from_path(car_config, GOOD, stamps=[0.0, 100.0], max_segments=50)


@pytest.mark.parametrize("changes, words", [
    ({"nominal_speed": 0.0}, "nominal_speed"),
    ({"nominal_speed": math.nan}, "nominal_speed"),
    ({"max_acceleration": -1.0}, "max_acceleration"),
    ({"turn_rate_fraction": 1.5}, "turn_rate_fraction"),
    ({"max_deviation": True}, "max_deviation"),
    ({"start_speed": 0.6}, "exceeds nominal_speed"),
    ({"end_speed": 0.6}, "exceeds nominal_speed"),
])
def test_speed_profile_validation(changes, words):
    with pytest.raises(ConfigError) as info:
        SpeedProfile(**changes)
    assert "\n" not in str(info.value) and words in str(info.value)


def test_speed_profile_settings_metadata():
    fields = {f.name: f for f in settings_fields(SpeedProfile())}
    assert set(fields) == {"nominal_speed", "max_acceleration", "turn_rate_fraction",
                           "max_deviation", "start_speed", "end_speed"}
    assert all(f.description for f in fields.values())
    assert "[m/s]" in fields["nominal_speed"].description
    assert "[m]" in fields["max_deviation"].description
    prof = settings_from_values(SpeedProfile(), {"nominal_speed": 1, "end_speed": 0.2})
    assert prof.nominal_speed == 1.0 and isinstance(prof.nominal_speed, float)
    assert prof.end_speed == 0.2


def test_start_and_end_speed(car_config):
    """Moving at the start and the end: the first and the last segment are not slow."""
    x = np.linspace(0.0, 3.0, 31)
    prof = SpeedProfile(start_speed=0.5, end_speed=0.5)
    ref = reference_from_path(car_config, np.c_[x, 0 * x, 0 * x], profile=prof)
    assert np.allclose(ref.controls[:, 0], 0.5, atol=1e-3)


# ----------------------------------------------------------------------------- property
def random_smooth_path(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A random smooth path (its heading a random smooth function of arc length) and the
    length of its chords."""
    n = int(rng.integers(8, 60))
    step = float(rng.uniform(0.03, 0.25))
    heading = float(rng.uniform(-math.pi, math.pi)) + np.cumsum(
        rng.normal(0.0, rng.uniform(0.0, 0.5), n))
    xy = np.r_[[[0.0, 0.0]], np.cumsum(step * np.c_[np.cos(heading), np.sin(heading)], axis=0)]
    xy += rng.uniform(-5.0, 5.0, 2)
    return tangent_poses(xy), step


def test_random_smooth_paths_are_within_limits_and_deviation(car_config):
    rng = np.random.default_rng(20240617)
    returned = {False: 0, True: 0}
    for i in range(40):
        poses, step = random_smooth_path(rng)
        timed = i % 2 == 1
        stamps = None
        if timed:
            speeds = rng.uniform(0.1, 1.0, len(poses) - 1)
            stamps = np.r_[0.0, np.cumsum(step / speeds)]
        prof = SpeedProfile(max_deviation=float(rng.choice([0.05, 0.1])))
        try:
            ref = reference_from_path(car_config, poses, stamps, profile=prof)
        except ConfigError as exc:
            assert "\n" not in str(exc)
            continue
        returned[timed] += 1
        assert ref.timed == timed
        check_returned(car_config, ref, poses[:, :2], prof.max_deviation)
    assert returned[False] >= 18        # the speed profile follows nearly every smooth path
    assert returned[True] >= 5
