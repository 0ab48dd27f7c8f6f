"""The simulator's events and the replanner's run status as plain data (ROS-free).

:class:`SimEventData` is what the simulator session (:mod:`core.executive.simulator`) emits and
what the receding-horizon executive (:mod:`core.executive.replanner`) consumes; on the ROS
graph it is a ``density_planner_msgs/SimEvent`` on ``/sim_events``
(``nodes/conversions.py`` maps one onto the other; the constants there are
:data:`EVENTS` in order, starting at 1). :class:`RunStatus` is one Algorithm 1 run, a
``density_planner_msgs/ReplanStatus`` on ``/replanner/status`` (constants
:data:`STATUSES`, from 1).

:func:`event_from_msg` and :func:`status_to_dict` read messages by attribute only, so
they work on the installed message classes and on the dynamic objects mcap_ros2 decodes
from a bag's own schemas (``analysis/bag_eval/reading.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.executive.odometry import odometry_uncertainty, quaternion_yaw
from density_planner_ros.core.model.uncertainty import InitialUncertainty

#: SimEvent.event constants 1..8, in this order (0 = UNKNOWN, never published)
EVENTS = ("holding", "executing", "segment_start", "continued", "segment_done",
          "goal_reached", "collision", "plan_rejected")
#: ReplanStatus.event constants 1..3 (0 = UNKNOWN)
STATUSES = ("plan", "infeasible", "error")
#: the events that carry an estimate plans are made from (estimate_id > 0)
ESTIMATE_EVENTS = ("holding", "segment_start")
#: the events that end a run
FINAL_EVENTS = ("goal_reached", "collision")
#: clearance reported when there is no obstacle (a finite number for the message)
NO_OBSTACLE_CLEARANCE = 1e9

#: the fields each event sets (SimEvent.msg), besides kind, hold_id, session and sim_time
EVENT_FIELDS = {
    "holding": ("reason", "estimate_id", "executed_segments"),
    "executing": ("plan_id", "planned_from", "segments", "plan_segments"),
    "segment_start": ("plan_id", "segment", "estimate_id", "verified_segments",
                      "executed_segments"),
    "continued": ("plan_id", "from_plan", "planned_from", "segment", "segments",
                  "plan_segments", "lead_time"),
    "segment_done": ("plan_id", "segment", "executed_segments", "min_clearance"),
    "goal_reached": ("position", "distance", "executed_segments", "min_clearance",
                     "path_length"),
    "collision": ("obstacle", "position", "executed_segments", "min_clearance",
                  "path_length"),
    "plan_rejected": ("plan_id", "reason"),
}


#: a hold as the replanner tells holds apart: (session, hold_id, estimate_id) -- by source,
#: never by magnitude (a restarted simulator counts holds from 1 again; one absurd hold_id
#: must not make every later hold look old)
HoldKey = tuple[int, int, int]


@dataclass(frozen=True)
class Estimate:
    """A state estimate as published: its id (0 = a stream estimate without one), the
    state (x, y[, z], theta) and its uncertainty (error std, disturbance bounds)."""

    id: int
    state: np.ndarray
    uncertainty: InitialUncertainty


@dataclass
class SimEventData:
    """One simulator event (the fields of SimEvent.msg; see :data:`EVENT_FIELDS`)."""

    kind: str
    hold_id: int = 0
    #: the simulator session that emitted it (random, drawn at its start; 0: unknown, e.g.
    #: a bag recorded before events stated it): hold ids count within one session
    session: int = 0
    plan_id: int = 0
    from_plan: int = 0
    planned_from: int = 0
    estimate: Estimate | None = None
    segment: int = -1
    segments: int = 0
    plan_segments: int = 0
    verified_segments: int = 0
    executed_segments: int = 0
    sim_time: float = 0.0
    lead_time: float = 0.0
    min_clearance: float = NO_OBSTACLE_CLEARANCE
    path_length: float = 0.0
    obstacle: int = -1
    position: tuple[float, ...] = ()
    distance: float = 0.0
    reason: str = ""
    #: plan_rejected: what kind of refusal it was (frame, stale, certificate, input);
    #: counted on /diagnostics, not published
    refusal: str = ""

    def __post_init__(self) -> None:
        if self.kind not in EVENTS:
            raise ConfigError(f"unknown event {self.kind!r}; expected one of {list(EVENTS)}")

    @property
    def estimate_id(self) -> int:
        return 0 if self.estimate is None else int(self.estimate.id)

    @property
    def hold_key(self) -> HoldKey:
        """Which hold this is, by its source: (session, hold_id, estimate_id)."""
        return int(self.session), int(self.hold_id), self.estimate_id

    def to_dict(self) -> dict[str, Any]:
        """The event as a dict with the keys its kind sets (``event``, ``hold_id``,
        ``sim_time`` and :data:`EVENT_FIELDS`; ``estimate`` as the state list; the segment
        index as ``index`` for segment_start / segment_done)."""
        out: dict[str, Any] = {"event": self.kind, "hold_id": int(self.hold_id),
                               "session": int(self.session), "sim_time": float(self.sim_time)}
        for name in EVENT_FIELDS[self.kind]:
            value = getattr(self, name)
            if name == "segment" and self.kind in ("segment_start", "segment_done"):
                name = "index"
            if name == "lead_time":
                name = "lead_time_s"
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, tuple):
                value = list(value)
            out[name] = value
        if self.estimate is not None:
            out["estimate"] = np.asarray(self.estimate.state, dtype=float).tolist()
        return out


@dataclass
class RunStatus:
    """One Algorithm 1 run of the replanner (ReplanStatus.msg)."""

    kind: str                          #: plan | infeasible | error
    reason: str = ""
    plan_id: int = 0
    hold_id: int = 0
    attempt: int = 0
    continues: int = 0
    segment: int = -1
    planned_from: int = 0
    used_reference: bool = False
    initial_plan_id: int = 0
    segments: int = 0
    feasible: bool = False
    initial_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    initial_total_risk: float = math.nan
    initial_total_risk_upper: float = math.nan
    initial_prefix_upper: list[float] = field(default_factory=list)
    first_unsafe_segment: int = -1
    total_risk: float = 0.0
    total_risk_upper: float = 0.0
    segment_risks: list[float] = field(default_factory=list)
    perturbed: list[int] = field(default_factory=list)
    nlp_calls: int = 0
    risk_calls: int = 0
    run_time: float = 0.0
    best_candidate_risk: float | None = None
    mean_error: list[float] = field(default_factory=list)
    threshold: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in STATUSES:
            raise ConfigError(f"unknown status {self.kind!r}; expected one of {list(STATUSES)}")

    def to_dict(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "kind"}
        out["event"] = self.kind
        out["initial_states"] = np.asarray(self.initial_states, dtype=float).tolist()
        out["time_s"] = self.run_time
        return out


# ----------------------------------------------------------------- reading messages
def _int(value: Any, name: str, low: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name} must be an integer, got {value!r:.40}")
    if int(value) < low:
        raise ConfigError(f"{name} must be >= {low}, got {value}")
    return int(value)


def _real(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r:.40}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be a finite number, got {value!r:.40}")
    return v


def odometry_state(msg: Any, state_dim: int) -> np.ndarray:
    """(x, y[, z], yaw) of an Odometry-shaped object; a non-finite pose is refused."""
    p = msg.pose.pose.position
    vals = [p.x, p.y] + ([p.z] if state_dim == 4 else []) + \
        [quaternion_yaw(msg.pose.pose.orientation)]
    q = np.asarray(vals, dtype=float)
    if not np.all(np.isfinite(q)):
        raise ConfigError("the estimate's pose is not finite")
    return q


def event_kind(msg: Any) -> str:
    code = msg.event
    if isinstance(code, (bytes, bytearray)):      # uint8 as a byte on some decoders
        code = int.from_bytes(code, "little")
    code = _int(code, "event")
    if not 1 <= code <= len(EVENTS):
        raise ConfigError(f"unknown event constant {code} (1..{len(EVENTS)})")
    return EVENTS[code - 1]


def event_from_msg(msg: Any, config: SystemConfig) -> SimEventData:
    """A SimEvent message (or an object with its attributes) as :class:`SimEventData`,
    validated: a known event constant; for holding and segment_start an estimate_id > 0
    and a finite estimate whose covariances are usable (``core.executive.odometry``); for
    executing, continued, segment_start, segment_done and plan_rejected a plan_id > 0;
    finite times. Raises :class:`ConfigError` with a one-line reason."""
    kind = event_kind(msg)
    est = None
    if kind in ESTIMATE_EVENTS:
        eid = _int(msg.estimate_id, f"{kind} event: estimate_id")
        if eid == 0:
            raise ConfigError(f"{kind} event without an estimate_id")
        try:
            state = odometry_state(msg.estimate, config.state_dim)
            unc = odometry_uncertainty(msg.estimate, config)
        except ConfigError as exc:
            raise ConfigError(f"{kind} event: estimate: {exc}") from None
        est = Estimate(eid, state, unc)
    if kind in ("executing", "continued", "segment_start", "segment_done", "plan_rejected"):
        if _int(msg.plan_id, f"{kind} event: plan_id") == 0:
            raise ConfigError(f"{kind} event without a plan_id")
    position = msg.position
    return SimEventData(
        kind, hold_id=_int(msg.hold_id, "hold_id"),
        # a bag recorded before events stated their session has no such field: session 0
        session=_int(getattr(msg, "session", 0), "session"), plan_id=int(msg.plan_id),
        from_plan=int(msg.from_plan), planned_from=int(msg.planned_from), estimate=est,
        segment=int(msg.segment), segments=int(msg.segments),
        plan_segments=int(msg.plan_segments), verified_segments=int(msg.verified_segments),
        executed_segments=int(msg.executed_segments),
        sim_time=_real(msg.sim_time, "sim_time"), lead_time=float(msg.lead_time),
        min_clearance=float(msg.min_clearance), path_length=float(msg.path_length),
        obstacle=int(msg.obstacle),
        position=tuple(float(v) for v in (position.x, position.y, position.z)
                       [:config.position_dim]),
        distance=float(msg.distance), reason=str(msg.reason))


def status_kind(msg: Any) -> str:
    code = msg.event
    if isinstance(code, (bytes, bytearray)):
        code = int.from_bytes(code, "little")
    code = _int(code, "event")
    if not 1 <= code <= len(STATUSES):
        raise ConfigError(f"unknown status constant {code} (1..{len(STATUSES)})")
    return STATUSES[code - 1]


def status_to_dict(msg: Any, state_dim: int | None = None) -> dict[str, Any]:
    """A ReplanStatus message (or an object with its attributes) as the dict of
    :meth:`RunStatus.to_dict`; ``initial_states`` reshaped with ``state_dim``."""
    out: dict[str, Any] = {"event": status_kind(msg)}
    for name in RunStatus.__dataclass_fields__:
        if name == "kind":
            continue
        v = getattr(msg, name)
        if isinstance(v, (str, bool, int, float)):
            out[name] = v
        else:
            out[name] = [float(x) if not isinstance(x, (int, np.integer)) else int(x)
                         for x in v]
    if state_dim:
        flat = np.asarray(out["initial_states"], dtype=float)
        out["initial_states"] = flat.reshape(-1, state_dim).tolist() if flat.size else []
    out["perturbed"] = [int(v) for v in out["perturbed"]]
    if out.get("best_candidate_risk", -1.0) < 0:
        out["best_candidate_risk"] = None
    out["time_s"] = out["run_time"]
    return out
