"""A planner's path (a ``nav_msgs/Path``: poses, maybe stamps) as a reference the risk
checker can check: reference states and piecewise-constant (v, omega) of the kinematic car.

A path from e.g. Nav2's planner server is geometry, usually without timing, while the risk
checker needs the reference controls of segments of ``L`` Euler steps (``L * dt`` seconds
each). This module turns one into the other, ROS-free (plain arrays), for the car only: a
``nav_msgs/Path`` is planar, the hovercraft's plans are 3-D. Users must know at which speed
their path is checked, so here is exactly how:

1. **Validation.** At least 2 finite poses ``(x, y, theta)``; of consecutive poses at one
   position only the last is kept (its heading and stamp); a path of zero length is
   refused. Only the first heading is used, as the start state's (it must be within 90
   degrees of the path's direction over its first :data:`START_WINDOW`): along the path
   the car's heading is its direction of travel. Stamps, if given, are taken relative to the
   first one and must increase strictly; they define the arc length ``s(t)``, linear
   between poses, and the speed each chord implies must be within the car's speed limit.
2. **Without stamps, a speed profile** (:class:`SpeedProfile`): on a resampling of the
   path every :data:`RESAMPLE_STEP`, the time-optimal speed under ``v <= nominal_speed``,
   ``v <= turn_rate_fraction * omega_limit / |kappa|`` (but not below :data:`MIN_SPEED`)
   and ``|dv/dt| <= max_acceleration``, from ``start_speed`` to ``end_speed`` (a forward
   and a backward pass, exact for constant acceleration between samples); integrating
   ``dt = ds / v`` gives ``s(t)``. ``kappa`` is
   the mean curvature a segment follows: the change of the path's heading, averaged over a
   window ``w`` of one segment's length at the nominal speed (with stamps: at the path's
   mean speed), between ``s - w/2`` and ``s + w/2``, over ``w`` (windows shrink near the
   path's ends to stay centred). The averaging also smooths a grid planner's staircase.
3. **Segments.** Boundaries at ``t_k = k * L * dt``, ``N = ceil(duration / (L * dt))``, the
   last boundary's target the path's end (the reference reaches it at ``t_N``, at or after
   the path's duration). Each segment starts from the *reference rollout's* state (no
   accumulated error) and aims at the path point ``s(t_{k+1})``: with ``alpha`` the angle
   between the heading and the chord to it, the turn that reaches it in ``L`` Euler steps
   is ``2 alpha L / (L - 1)`` (a constant (v, omega) moves the Euler points on a regular
   polygon). Aiming at positions alone leaves a heading error that flips sign every segment
   and never decays, so except on the last segment the turn is the mean of that turn and
   the turn to the path's window-averaged heading at the target: the least-squares
   compromise between the two, which removes a small offset within two segments. The speed
   makes the segment's chord reach the target's projection on it. Both are clipped to the
   control limits (and at most half a turn per segment, v >= 0: no reversing); a clipped
   control is named in the reason when the check of step 4 then fails.
4. **Check.** Every rollout state must be within ``max_deviation`` of the path polyline,
   and every segment must end within ``max_deviation`` of its target (on time).
5. **Repair or refusal.** A stamped path that fails 4 is refused with the reason. A path
   without stamps is instead slowed down where it failed (the failing and the previous
   segment's stretch, to :data:`SLOWDOWN` x its top speed there) and fitted again, up to
   :data:`MAX_SLOWDOWNS` times or until that stretch's top speed would fall below
   :data:`MIN_SPEED`; then it is refused with the last reason. More than ``max_segments``
   segments are refused too. Every refusal is a one-line :class:`ConfigError`; a returned
   :class:`PathReference` always has controls within the limits and the measured
   deviation within ``max_deviation``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from density_planner_ros.core.model.config import ConfigError, SystemConfig, short_repr
from density_planner_ros.core.model.settings import setting, validate_settings
from density_planner_ros.core.model.systems import TrackingSystem, wrap_angle

#: Spacing of the resampled path the speed profile is computed on [m].
RESAMPLE_STEP = 0.01
#: A stretch that could not be followed is slowed to this fraction of its top speed.
SLOWDOWN = 0.7
#: Most slowdowns of a path without stamps before it is refused.
MAX_SLOWDOWNS = 40
#: A stretch is not slowed below this speed [m/s]: the path is refused instead.
MIN_SPEED = 0.02
#: The start heading is compared with the path's mean direction over this length [m].
START_WINDOW = 0.1
#: Consecutive poses closer than this are at one position [m].
SAME_POSITION = 1e-9
#: A control clipped by less than this (relative) is rounding, not named in a reason.
CLIP_TOLERANCE = 1e-9
#: Most point x polyline-segment pairs in one vectorised distance computation.
DISTANCE_CHUNK = 2_000_000


@dataclass(frozen=True)
class SpeedProfile:
    """How a path without stamps is timed, and how closely the reference must follow any
    path (module doc, steps 2 and 4)."""

    nominal_speed: float = setting(0.5, "Cruise speed of a path without stamps (at most "
                                   "the car's speed limit)", unit="m/s", range=(0.01, 100.0))
    max_acceleration: float = setting(0.5, "Largest speed change along a path without "
                                      "stamps", unit="m/s^2", range=(0.01, 100.0))
    turn_rate_fraction: float = setting(0.8, "Fraction of the turn-rate limit the speed "
                                        "profile may use on curves (v <= fraction x omega "
                                        "limit / curvature); the rest is room for the "
                                        "segment fit", range=(0.05, 1.0))
    max_deviation: float = setting(0.10, "Largest distance allowed between the reference "
                                   "and the path polyline, and between each segment's end "
                                   "and its target on the path", unit="m",
                                   range=(0.001, 10.0))
    start_speed: float = setting(0.0, "Speed at the path's start (0: from rest), at most "
                                 "nominal_speed", unit="m/s", range=(0.0, 100.0))
    end_speed: float = setting(0.0, "Speed at the path's end (0: to rest), at most "
                               "nominal_speed", unit="m/s", range=(0.0, 100.0))

    def __post_init__(self) -> None:
        validate_settings(self)
        for name in ("start_speed", "end_speed"):
            if getattr(self, name) > self.nominal_speed:
                raise ConfigError(f"{name} {getattr(self, name)!r} exceeds nominal_speed "
                                  f"{self.nominal_speed!r}")


@dataclass(frozen=True)
class PathReference:
    """A path as the risk checker's reference: ``states`` is
    ``TrackingSystem(config).reference_rollout(start, controls, steps_per_segment)``."""

    start: np.ndarray            #: (3,) the first pose (of merged duplicates the last),
                                 #: heading wrapped to [-pi, pi)
    controls: np.ndarray         #: (N, 2) piecewise-constant (v, omega)
    states: np.ndarray           #: (N*L+1, 3) reference rollout
    steps_per_segment: int       #: L
    times: np.ndarray            #: (N+1,) segment boundary times [s], k * L * dt
    max_deviation: float         #: largest distance of a state to the path polyline [m]
    length: float                #: path length [m]
    timed: bool                  #: whether the path's stamps gave the timing

    def summary(self) -> dict[str, Any]:
        """What a result records about how its reference was derived from a path (plain
        data: the timing the path was checked at and how closely it is followed)."""
        return {"segments": len(self.controls), "steps_per_segment": self.steps_per_segment,
                "duration": float(self.times[-1]), "length": self.length,
                "max_deviation": self.max_deviation, "timed": self.timed,
                "max_speed": float(self.controls[:, 0].max()),
                "max_turn_rate": float(np.abs(self.controls[:, 1]).max())}


class _Unfollowable(ConfigError):
    """One segment cannot be followed; ``segment`` says which (for the slowdown)."""

    def __init__(self, segment: int, reason: str):
        super().__init__(reason)
        self.segment = segment


def reference_from_path(config: SystemConfig, poses: Any, stamps: Any = None,
                        profile: SpeedProfile = SpeedProfile(),
                        steps_per_segment: int | None = None,
                        max_segments: int = 1000) -> PathReference:
    """The reference of a path of poses ``(K, 3)`` ``[x, y, theta]`` with optional stamps
    ``(K,)`` [s], timed by the stamps or else by ``profile`` (module doc; its
    ``max_deviation`` applies to stamped paths too). ``steps_per_segment`` defaults to the
    config's horizon. Raises a one-line :class:`ConfigError` for bad input or a path the car
    cannot follow."""
    if not config.planar:
        raise ConfigError(f"path references are for planar robots (a nav_msgs/Path is "
                          f"planar; the {config.system}'s plans are 3-D)")
    L = config.horizon if steps_per_segment is None else steps_per_segment
    if not _is_int(L) or L < 2:
        raise ConfigError(f"steps_per_segment must be an integer >= 2 (one Euler step cannot "
                          f"turn towards a target), got {short_repr(L)}")
    if not _is_int(max_segments) or max_segments < 1:
        raise ConfigError(f"max_segments must be an integer >= 1, got {short_repr(max_segments)}")
    if not isinstance(profile, SpeedProfile):
        raise ConfigError(f"profile must be a SpeedProfile, got {type(profile).__name__}")
    xy, heading, times, kept = _validated_path(poses, stamps)
    start = np.array([xy[0, 0], xy[0, 1], float(wrap_angle(heading))])
    system = TrackingSystem(config)
    L, max_segments = int(L), int(max_segments)
    if times is None:
        controls, deviation = _untimed(system, xy, start, profile, L, max_segments)
    else:
        controls, deviation = _timed(system, xy, times, kept, start, profile.max_deviation,
                                     L, max_segments)
    return PathReference(start=start, controls=controls,
                         states=system.reference_rollout(start, controls, L),
                         steps_per_segment=L,
                         times=np.arange(len(controls) + 1) * (L * system.dt),
                         max_deviation=deviation, length=float(_arc_length(xy)[-1]),
                         timed=times is not None)


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


# ---------------------------------------------------------------------------- validation
def _validated_path(poses: Any, stamps: Any
                    ) -> tuple[np.ndarray, float, np.ndarray | None, np.ndarray]:
    """Positions without consecutive duplicates, the start heading, the stamps of the kept
    poses relative to the first (or None) and the kept poses' indices in the input (for
    messages). Of a run of poses at one position the last is kept (heading and stamp)."""
    p = _float_array("poses", poses)
    if p.size == 0:
        raise ConfigError("the path is empty")
    if p.ndim != 2 or p.shape[1] != 3:
        raise ConfigError(f"poses must have shape (K, 3) [x, y, theta], got shape {p.shape}")
    if len(p) < 2:
        raise ConfigError(f"a path needs at least 2 poses, got {len(p)}")
    bad = np.flatnonzero(~np.isfinite(p).all(axis=1))
    if bad.size:
        raise ConfigError(f"pose {bad[0]} is not finite: {short_repr(p[bad[0]].tolist())}")
    t = None
    if stamps is not None:
        t = _float_array("stamps", stamps)
        if t.shape != (len(p),):
            raise ConfigError(f"stamps must have one entry per pose ({len(p)}), got shape "
                              f"{t.shape}")
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise ConfigError(f"stamp {bad[0]} is not finite: {t[bad[0]]!r}")
    step = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
    kept = np.flatnonzero(np.append(step > SAME_POSITION, True))
    if len(kept) < 2:
        raise ConfigError("the path has no length: all its poses are at one position")
    if t is not None:
        t = t[kept]
        late = np.flatnonzero(np.diff(t) <= 0)
        if late.size:
            i = late[0]
            raise ConfigError(f"stamps must increase strictly: stamp {kept[i + 1]} "
                              f"({t[i + 1]!r} s) is not after stamp {kept[i]} ({t[i]!r} s)")
        t = t - t[0]
    return p[kept, :2], float(p[kept[0], 2]), t, kept


def _float_array(name: str, value: Any) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be an array of numbers, got {short_repr(value)} "
                          f"({type(exc).__name__})") from None


def _arc_length(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


# ------------------------------------------------------------------------------ geometry
@dataclass(frozen=True)
class _Polyline:
    """The validated path (its segments for distances) and its resampling every
    ~:data:`RESAMPLE_STEP`, whose chords' headings give the window-averaged heading and
    curvature (module doc, step 2)."""

    xy: np.ndarray             #: (K, 2) positions, no consecutive duplicates
    s: np.ndarray              #: (K,) arc length at each position [m]
    fine_s: np.ndarray         #: (n,) resampled arc lengths, n >= 3
    chord_heading: np.ndarray  #: (n-1,) unwrapped heading of each resampled chord
    heading_integral: np.ndarray  #: (n,) integral of the heading over arc length to fine_s

    @classmethod
    def of(cls, xy: np.ndarray) -> "_Polyline":
        s = _arc_length(xy)
        fine_s = np.linspace(0.0, s[-1], max(3, math.ceil(s[-1] / RESAMPLE_STEP) + 1))
        d = np.diff(np.stack([np.interp(fine_s, s, xy[:, 0]),
                              np.interp(fine_s, s, xy[:, 1])], axis=-1), axis=0)
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        integral = np.concatenate([[0.0], np.cumsum(heading * np.diff(fine_s))])
        return cls(xy, s, fine_s, heading, integral)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def points(self, s: np.ndarray) -> np.ndarray:
        """Positions at arc lengths ``s`` (on the polyline)."""
        return np.stack([np.interp(s, self.s, self.xy[:, 0]),
                         np.interp(s, self.s, self.xy[:, 1])], axis=-1)

    def _window(self, s: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
        """The window of ``width`` centred at ``s``, narrowed near the path's ends to stay
        centred (a one-sided window would lag on a curve), at least a resampling step."""
        half = np.maximum(np.minimum(width / 2, np.minimum(s, self.length - s)),
                          RESAMPLE_STEP / 2)
        return np.maximum(s - half, 0.0), np.minimum(s + half, self.length)

    def average_heading(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The (unwrapped) heading averaged over arc lengths ``a`` to ``b > a``."""
        return (np.interp(b, self.fine_s, self.heading_integral)
                - np.interp(a, self.fine_s, self.heading_integral)) / (b - a)

    def mean_heading(self, s: np.ndarray, width: float) -> np.ndarray:
        """The heading averaged over the window of ``width`` centred at ``s`` (on a circle
        the tangent)."""
        return self.average_heading(*self._window(s, width))

    def mean_curvature(self, s: np.ndarray, width: float) -> np.ndarray:
        """The change of :meth:`mean_heading` across the window at ``s``, over its length."""
        a, b = self._window(s, width)
        return (self.mean_heading(b, width) - self.mean_heading(a, width)) / (b - a)

    def max_distance(self, points: np.ndarray, within: float) -> float:
        """Largest distance of ``points`` (M, 2) to the polyline. Only the polyline
        segments whose bounding box comes within ``within`` of the points' can be closer
        than that, so those are tried first; all of them only when that is not enough."""
        a, b = self.xy[:-1], self.xy[1:]
        lo, hi = points.min(axis=0) - within, points.max(axis=0) + within
        near = np.flatnonzero(np.all((np.maximum(a, b) >= lo) & (np.minimum(a, b) <= hi),
                                     axis=1))
        if near.size:
            d = float(_distances(points, a[near], b[near]).max())
            if d <= within:
                return d
        return float(_distances(points, a, b).max())


def _distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each point to the nearest segment ``a[j] -> b[j]``, vectorised in
    chunks of at most :data:`DISTANCE_CHUNK` pairs."""
    ab = b - a
    len2 = np.einsum("ij,ij->i", ab, ab)
    out = np.empty(len(points))
    rows = max(1, DISTANCE_CHUNK // len(a))
    for i in range(0, len(points), rows):
        rel = points[i:i + rows, None, :] - a[None]
        t = np.clip(np.einsum("mkj,kj->mk", rel, ab) / len2, 0.0, 1.0)
        out[i:i + rows] = np.linalg.norm(rel - t[..., None] * ab, axis=-1).min(axis=1)
    return out


def _check_start(path: _Polyline, heading: float) -> None:
    """The start heading must point along the path's mean direction over its first
    :data:`START_WINDOW` (a grid planner's first step may be sideways): the car cannot
    reverse."""
    first = np.array([min(START_WINDOW, path.length)])
    off = float(wrap_angle(path.average_heading(np.zeros(1), first)[0] - heading))
    if abs(off) > math.pi / 2:
        raise ConfigError(f"the first pose's heading is {math.degrees(abs(off)):.0f} degrees "
                          f"off the path's initial direction (the car cannot reverse)")


# ------------------------------------------------------------------------------- timing
def _speed_profile(s: np.ndarray, cap: np.ndarray, profile: SpeedProfile) -> np.ndarray:
    """Time-optimal speed at arc lengths ``s`` under ``cap`` and the acceleration limit.

    The forward pass ``v_i^2 = min(cap_i^2, v_{i-1}^2 + 2 a ds)`` is, unrolled,
    ``2 a s_i + min_{j <= i} (cap_j^2 - 2 a s_j)``: a cumulative minimum; the backward pass
    likewise from the end."""
    a2 = 2.0 * profile.max_acceleration
    c2 = np.square(cap)
    c2[0] = min(c2[0], profile.start_speed ** 2)
    c2[-1] = min(c2[-1], profile.end_speed ** 2)
    forward = a2 * s + np.minimum.accumulate(c2 - a2 * s)
    to_end = s[-1] - s
    backward = a2 * to_end + np.minimum.accumulate((c2 - a2 * to_end)[::-1])[::-1]
    return np.sqrt(np.maximum(np.minimum(forward, backward), 0.0))


def _times(s: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Time at each arc length: constant acceleration between samples, dt = 2 ds / (v0 + v1)."""
    return np.concatenate([[0.0], np.cumsum(2.0 * np.diff(s) / (speed[:-1] + speed[1:]))])


def _segment_count(duration: float, segment_duration: float) -> int:
    """Segments that cover ``duration`` (a rounding error does not add one)."""
    return max(1, math.ceil(duration / segment_duration - 1e-9))


def _untimed(system: TrackingSystem, xy: np.ndarray, start: np.ndarray,
             profile: SpeedProfile, L: int, max_segments: int) -> tuple[np.ndarray, float]:
    """Controls and deviation of a path timed by ``profile``, slowed where it cannot be
    followed (module doc, steps 2 to 5)."""
    fit = _Fit(system, L, profile.max_deviation)
    if profile.nominal_speed > fit.high[0]:
        raise ConfigError(f"nominal_speed {profile.nominal_speed:g} m/s exceeds the car's speed "
                          f"limit {fit.high[0]:g} m/s")
    length = float(_arc_length(xy)[-1])
    if length > max_segments * fit.duration * profile.nominal_speed:
        raise ConfigError(f"the path is {length:.1f} m long: more than max_segments "
                          f"({max_segments}) segments of {fit.duration:g} s at nominal_speed "
                          f"{profile.nominal_speed:g} m/s")
    path = _Polyline.of(xy)
    width = max(profile.nominal_speed * fit.duration, 5 * RESAMPLE_STEP)
    _check_start(path, start[2])
    kappa = path.mean_curvature(path.fine_s, width)
    turn_limit = np.maximum(np.where(kappa >= 0, fit.high[1], -fit.low[1]), 0.0)
    with np.errstate(divide="ignore"):
        curve_cap = profile.turn_rate_fraction * turn_limit / np.abs(kappa)
    cap = np.minimum(profile.nominal_speed, np.maximum(curve_cap, MIN_SPEED))
    for slowdowns in range(MAX_SLOWDOWNS + 1):
        speed = _speed_profile(path.fine_s, cap, profile)
        t = _times(path.fine_s, speed)
        n = _segment_count(t[-1], fit.duration)
        if n > max_segments:
            slowed = f" (slowed {slowdowns} times where it could not be followed)" \
                if slowdowns else ""
            raise ConfigError(f"the path needs {n} segments of {fit.duration:g} s at its speed "
                              f"profile{slowed}, more than max_segments {max_segments}")
        bounds = np.interp(np.arange(1, n + 1) * fit.duration, t, path.fine_s)
        bounds[-1] = path.length
        try:
            return fit.run(start, path, bounds, width)
        except _Unfollowable as exc:
            failure = exc
        # slow down the stretch of the failing and the previous segment
        lo = bounds[failure.segment - 2] if failure.segment >= 2 else 0.0
        i0 = max(0, int(np.searchsorted(path.fine_s, lo, side="right")) - 1)
        i1 = int(np.searchsorted(path.fine_s, bounds[failure.segment], side="left")) + 1
        top = float(speed[i0:i1].max())
        if SLOWDOWN * top < MIN_SPEED:
            raise ConfigError(f"the path cannot be followed even at {top:.2f} m/s there: "
                              f"{failure}")
        cap[i0:i1] = np.minimum(cap[i0:i1], SLOWDOWN * top)
    raise ConfigError(f"the path cannot be followed after {MAX_SLOWDOWNS} slowdowns: {failure}")


def _timed(system: TrackingSystem, xy: np.ndarray, times: np.ndarray, kept: np.ndarray,
           start: np.ndarray, max_deviation: float, L: int,
           max_segments: int) -> tuple[np.ndarray, float]:
    """Controls and deviation of a path timed by its stamps (module doc, steps 1, 3 to 5)."""
    fit = _Fit(system, L, max_deviation)
    s = _arc_length(xy)
    speed = np.diff(s) / np.diff(times)
    i = int(np.argmax(speed))
    if speed[i] > fit.high[0]:
        raise ConfigError(f"poses {kept[i]} and {kept[i + 1]} are {s[i + 1] - s[i]:.3g} m apart "
                          f"{times[i + 1] - times[i]:.3g} s later: {speed[i]:.2f} m/s, beyond "
                          f"the speed limit {fit.high[0]:g} m/s")
    n = _segment_count(times[-1], fit.duration)
    if n > max_segments:
        raise ConfigError(f"the path's stamps span {times[-1]:.1f} s: {n} segments of "
                          f"{fit.duration:g} s, more than max_segments {max_segments}")
    path = _Polyline.of(xy)
    width = max(path.length / times[-1] * fit.duration, 5 * RESAMPLE_STEP)
    _check_start(path, start[2])
    bounds = np.interp(np.arange(1, n + 1) * fit.duration, times, s)
    bounds[-1] = path.length
    try:
        return fit.run(start, path, bounds, width)
    except _Unfollowable as exc:
        raise ConfigError(f"the path cannot be followed at its stamps' timing: {exc}") from None


# -------------------------------------------------------------------------- segment fit
class _Fit:
    """The segment fit of module doc step 3 and the checks of step 4."""

    def __init__(self, system: TrackingSystem, steps_per_segment: int, max_deviation: float):
        self.system = system
        self.L = steps_per_segment
        self.duration = steps_per_segment * system.dt
        self.max_deviation = max_deviation
        self.low = np.asarray(system.config.control_low, dtype=float)
        self.high = np.asarray(system.config.control_high, dtype=float)

    def run(self, start: np.ndarray, path: _Polyline, bounds: np.ndarray,
            width: float) -> tuple[np.ndarray, float]:
        """Controls of the segments ending at arc lengths ``bounds`` and the largest distance
        of their rollout to the path; raises :class:`_Unfollowable` at the first failure."""
        targets = path.points(bounds)
        headings = path.mean_heading(bounds, width)
        controls = np.empty((len(bounds), 2))
        clipped: dict[int, str] = {}
        q, worst, m = start, 0.0, self.max_deviation
        for k in range(len(bounds)):
            last = k == len(bounds) - 1
            controls[k], why = self.control(q, targets[k], None if last else headings[k])
            if why:
                clipped[k] = f"segment {k} {why}"
            states = self.system.reference_rollout(q, controls[k], self.L)
            q = states[-1]
            deviation = path.max_distance(states[1:, :2], m)
            miss = float(np.hypot(*(q[:2] - targets[k])))
            reason = ""
            if deviation > m:
                reason = (f"segment {k}'s reference passes {deviation:.3f} m from the path, "
                          f"beyond max_deviation {m:g} m")
            elif miss > m:
                reason = (f"segment {k} ends {miss:.3f} m from its target on the path (at "
                          f"t = {(k + 1) * self.duration:g} s), beyond max_deviation {m:g} m")
            if reason:   # name a clipped control of this or the previous segment, the cause
                cause = clipped.get(k) or clipped.get(k - 1)
                raise _Unfollowable(k, f"{reason} ({cause})" if cause else reason)
            worst = max(worst, deviation)
        return controls, worst

    def control(self, q: np.ndarray, target: np.ndarray,
                heading: float | None) -> tuple[np.ndarray, str]:
        """(v, omega) from state ``q`` towards ``target`` (module doc, step 3; with the
        path's ``heading`` there unless on the last segment), and why it was clipped ("" if
        it was not)."""
        chord = target - q[:2]
        c = float(np.hypot(*chord))
        alpha = 0.0
        if c > SAME_POSITION:
            alpha = float(wrap_angle(np.arctan2(chord[1], chord[0]) - q[2]))
        turn = 2.0 * alpha * self.L / (self.L - 1)
        if heading is not None:
            turn = 0.5 * turn + 0.5 * float(wrap_angle(heading - q[2]))
        need_omega = turn / self.duration
        half_turn = math.pi / self.duration
        omega = float(np.clip(need_omega, max(self.low[1], -half_turn),
                              min(self.high[1], half_turn)))
        phi = omega * self.system.dt
        # L Euler steps of (v, omega) move v dt sin(L phi / 2) / sin(phi / 2) along the
        # direction heading + (L - 1) phi / 2: reach the target's projection on it
        gain = self.L * np.sinc(self.L * phi / (2 * math.pi)) / np.sinc(phi / (2 * math.pi))
        need_v = c * math.cos(alpha - (self.L - 1) * phi / 2) / (self.system.dt * gain)
        v = float(np.clip(need_v, self.low[0], self.high[0]))
        why = ""
        if abs(need_omega - omega) > CLIP_TOLERANCE * max(1.0, abs(omega)):
            why = (f"needs omega = {need_omega:.2f} rad/s, beyond the limit {omega:g} rad/s: a "
                   f"turn too sharp for the path's timing")
        elif need_v < 0 and v == 0:
            why = "has its target behind the car, which cannot reverse"
        elif abs(need_v - v) > CLIP_TOLERANCE * max(1.0, abs(v)):
            why = f"needs v = {need_v:.2f} m/s, beyond the limit {v:g} m/s"
        return np.array([v, omega]), why
