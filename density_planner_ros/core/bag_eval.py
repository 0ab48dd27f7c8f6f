"""Offline evaluation of a recorded run (``density-planner bag-eval``).

For every plan in a bag -- ``/safe_trajectory`` with its ``/safe_risk_report`` (the
replanner's verified plans) and ``/reference_trajectory`` with its ``/risk_report`` (the
NLP's nominal plans) -- the risk is recomputed with the core (``build_scenario``,
``make_flow``, ``make_estimator``) from what the bag holds:

* the plan's start, controls and steps per segment (the message);
* the obstacles of the latest ``/scenario`` received before the plan's (last) report --
  the risk estimator reports a plan again when the world changes, the last report counts;
* the initial uncertainty of the estimate the plan was made from: the ``/sim_events``
  event (``holding`` or ``segment_start``) whose ``estimate_id`` is the plan's
  ``planned_from`` carries it (what the replanner used: its covariance; for a segment start
  its tracking error to the plan's first state is the mean, a hold's plan starts at the
  estimate), else the latest ``/state_estimate`` before the plan's stamp with its offset
  from the plan's start as the mean error (how risk_estimator judges a
  /reference_trajectory), else the config defaults. A bag recorded before plans carried
  ``planned_from`` (``/sim_events`` as JSON in std_msgs/String) is matched as it was then:
  the latest estimate before the plan's stamp whose pose is the plan's start, or the
  latest segment-start estimate;
* the threshold of the online report; by default the online report's estimator, flow and
  sample count (``RiskReport.estimator`` = "name/flow"), seed 0 (the node's default).

The recomputed total risk is compared with the online one (``rtol``/``atol``; with the
online estimator settings the two are the same computation; a plan the node refused for
when it arrived, ``invalid_kind`` ``stale``, is not compared), and both with what happened:
the executed path (``/odom``, the true robot), its minimum clearance to the obstacles,
collision, goal, time (``/sim_events``). Outputs: a table, a JSON report and a PNG (the
run with the obstacles, the plans coloured by risk, and the risk over time).

Messages are decoded with ``mcap_ros2`` from the schema text in the file only: this
module needs no ROS installation and no installed message packages.

A cut-short or corrupted bag is evaluated from what is readable (its complete chunks whose
CRC holds; see :mod:`density_planner_ros.bag.reader`); a message that does not decode and a
topic of another type than expected are skipped. The report's ``bag`` entry (and the
table's first line) says what was wrong and how many messages were read.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from density_planner_ros.core.config import ConfigError, SystemConfig, load_system_config
from density_planner_ros.core.events import event_from_msg
from density_planner_ros.core.geometry import Obstacle, clearance, inside
from density_planner_ros.core.odometry import odometry_uncertainty, quaternion_yaw  # noqa: F401
from density_planner_ros.core.odometry import frame_pose, states_in_frame, static_frames
from density_planner_ros.core.systems import TrackingSystem, same_state
from density_planner_ros.core.uncertainty import InitialUncertainty
from density_planner_ros.nodes import interfaces as ifc   # ROS-free: names only

#: plan kind -> (plan topic, report topic); names relative to the bag's namespace
#: (nodes/interfaces.py; :func:`~density_planner_ros.nodes.interfaces.bag_namespace`).
PLAN_TOPICS = {"safe": (ifc.SAFE_TRAJECTORY.name, ifc.SAFE_RISK_REPORT.name),
               "reference": (ifc.REFERENCE_TRAJECTORY.name, ifc.RISK_REPORT.name)}
#: The type each topic must have; a topic recorded with another type is skipped.
TOPIC_TYPES = {i.name: i.type for i in (
    ifc.SCENARIO, ifc.STATE_ESTIMATE, ifc.ODOM, ifc.TF_STATIC, ifc.SIM_EVENTS,
    ifc.SAFE_TRAJECTORY, ifc.REFERENCE_TRAJECTORY, ifc.SAFE_RISK_REPORT, ifc.RISK_REPORT)}
#: Types of bags recorded before the typed events, also read (``/sim_events`` as JSON).
LEGACY_TOPIC_TYPES = {ifc.SIM_EVENTS.name: "std_msgs/msg/String"}


# ----------------------------------------------------------------- message helpers
# The same conventions as density_planner_ros.nodes.conversions, on duck-typed messages
# (mcap_ros2's dynamic objects), without importing any ROS package.
def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def odometry_state(msg: Any, config: SystemConfig) -> np.ndarray:
    p = msg.pose.pose.position
    vals = [p.x, p.y] + ([p.z] if config.state_dim == 4 else []) + \
        [quaternion_yaw(msg.pose.pose.orientation)]
    return np.asarray(vals, dtype=float)


def odom_in_frame(odom: Sequence[tuple[int, Any]], tf_static: Sequence[Any], frame: str,
                  config: SystemConfig) -> np.ndarray:
    """The true states of ``/odom`` in the scenario's ``frame``: a message in another frame
    (``odom``, REP 105) goes through the bag's ``/tf_static`` (``map -> odom``); bags from
    before TF have ``/odom`` in ``map`` already. No transform to ``frame``: ConfigError."""
    frames = static_frames(tf_static)
    out = []
    for _, m in odom:
        q = odometry_state(m, config)
        source = str(m.header.frame_id) or frame
        if frame and source != frame:       # an empty frame is the scenario's own
            pose = frame_pose(frames, frame, source)
            if pose is None:
                raise ConfigError(f"/odom is in frame {source!r} but the bag's /tf_static "
                                  f"has no transform {frame} -> {source}")
            q = states_in_frame(q, pose, config.state_dim)[0]
        out.append(q)
    return np.asarray(out) if out else np.zeros((0, config.state_dim))


def trajectory_arrays(msg: Any, config: SystemConfig) -> tuple[np.ndarray, np.ndarray, int]:
    if msg.system != config.system:
        raise ConfigError(f"trajectory is for {msg.system!r}, the run is {config.system!r}")
    m, n, L = config.control_dim, config.state_dim, int(msg.steps_per_segment)
    controls = np.asarray(msg.controls, dtype=float)
    states = np.asarray(msg.states, dtype=float)
    if L < 1 or controls.size == 0 or controls.size % m:
        raise ConfigError("malformed trajectory controls")
    controls = controls.reshape(-1, m)
    if states.size != (controls.shape[0] * L + 1) * n:
        raise ConfigError("malformed trajectory states")
    return states.reshape(-1, n), controls, L


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def parse_event(text: str) -> tuple[dict[str, Any] | None, str]:
    """A ``/sim_events`` message (JSON text) as the simulator publishes it, or (None, why)
    for one the evaluation cannot use: not JSON, not a JSON object, no event name, or an
    event the evaluation reads whose fields it cannot use (executing/continued: ``plan_id``
    missing or not an integer, ``segments`` not an integer >= 0; goal_reached/collision:
    ``sim_time`` not a number; segment_start: ``estimate`` not a list of numbers)."""
    try:
        ev = json.loads(text)
    except (ValueError, RecursionError) as exc:
        return None, f"not JSON ({type(exc).__name__})"
    if not isinstance(ev, dict):
        shown = text if len(text) <= 40 else text[:37] + "..."
        return None, f"a JSON {type(ev).__name__}, not an object: {shown!r}"
    kind = ev.get("event")
    if not isinstance(kind, str):
        return None, f"no event name (event={kind!r})"
    if kind in ("executing", "continued"):
        if not _is_int(ev.get("plan_id")):
            return None, f"{kind!r} event without an integer plan_id ({ev.get('plan_id')!r})"
    if kind in ("executing", "continued") and "segments" in ev and not (
            _is_int(ev["segments"]) and ev["segments"] >= 0):
        return None, f"{kind!r} event with segments {ev['segments']!r}"
    if kind in ("goal_reached", "collision") and ev.get("sim_time") is not None and \
            not _is_real(ev["sim_time"]):
        return None, f"{kind!r} event with sim_time {ev['sim_time']!r}"
    if kind == "segment_start" and "estimate" in ev and not (
            isinstance(ev["estimate"], list) and all(_is_real(v) for v in ev["estimate"])):
        return None, f"{kind!r} event with a malformed estimate"
    return ev, ""


def bad_events_text(bag_info: dict[str, Any]) -> str:
    """One line: how many /sim_events were skipped and the first one's reason."""
    n = bag_info.get("bad_events", 0)
    return (f"skipped {n} malformed /sim_events message{'s' if n != 1 else ''} (first "
            f"{bag_info.get('first_bad_event', '')})")


def parse_sim_event(msg: Any, config: SystemConfig) -> tuple[dict | None, str, Any]:
    """A recorded ``/sim_events`` message as the event dict (keys of
    :meth:`~density_planner_ros.core.events.SimEventData.to_dict`, plus ``estimate_id``),
    the reason it cannot be used, and the event's estimate (an Odometry-shaped object, or
    None). A SimEvent is validated as the replanner validates it
    (:func:`~density_planner_ros.core.events.event_from_msg`); a std_msgs/String of an
    older bag is read as JSON (:func:`parse_event`)."""
    if hasattr(msg, "data") and not hasattr(msg, "event"):
        ev, why = parse_event(msg.data)
        return ev, why, None
    try:
        data = event_from_msg(msg, config)
    except (ConfigError, TypeError, ValueError, AttributeError) as exc:
        return None, f"unusable SimEvent: {exc}", None
    ev = data.to_dict()
    ev["estimate_id"] = data.estimate_id
    return ev, "", (msg.estimate if data.estimate is not None else None)


def scenario_obstacles(msg: Any, config: SystemConfig) -> tuple[Obstacle, ...]:
    p = config.position_dim
    return tuple(Obstacle(tuple((o.center.x, o.center.y, o.center.z)[:p]), o.radius)
                 for o in msg.obstacles)


# ----------------------------------------------------------------- data
@dataclass
class PlanEval:
    kind: str                       # "safe" | "reference"
    plan_id: int
    t_s: float                      # receive time of the plan, from the bag start
    segments: int
    online_valid: bool | None
    online_risk: float | None
    online_safe: bool | None
    online_estimator: str
    online_samples: int
    threshold: float
    risk: float | None              # recomputed
    valid: bool
    safe: bool
    reason: str
    estimator: str
    flow: str
    samples: int
    seed: int
    compute_time_s: float
    uncertainty_source: str
    initial_std: list[float]
    disturbance_bounds: list[float]
    abs_diff: float | None
    rel_diff: float | None
    agree: bool | None
    same_decision: bool | None
    executed: bool
    executed_segments: int
    executed_min_clearance_m: float | None
    executed_collision: bool
    plan_min_clearance_m: float | None
    online_reports: int = 0
    segment_risks: list[float] = field(default_factory=list)
    online_segment_risks: list[float] = field(default_factory=list)
    states: list[list[float]] = field(default_factory=list, repr=False)


@dataclass
class BagEvaluation:
    bag: str
    system: str
    plans: list[PlanEval]
    run: dict[str, Any]
    settings: dict[str, Any]
    wall_time_s: float
    path: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    path_t: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    obstacles: tuple[Obstacle, ...] = ()
    goal: list[float] | None = None
    goal_tolerance: float | None = None
    #: the file: complete, problem (what is wrong with it), messages read, undecodable,
    #: skipped topics (foreign types)
    bag_info: dict[str, Any] = field(default_factory=dict)

    @property
    def all_agree(self) -> bool:
        return all(p.agree for p in self.plans if p.agree is not None)

    @property
    def reproduced(self) -> bool:
        """Every online verdict reproduced, and every certified (safe) plan's number too: a
        /reference_trajectory judged on the topic path used whichever estimate the node held
        when it arrived, which the bag's order pins down only to a message or two, so its
        number may differ slightly where its verdict does not."""
        compared = [p for p in self.plans if p.agree is not None]
        return all(p.same_decision for p in compared) and \
            all(p.agree for p in compared if p.kind == "safe")

    def summary(self) -> dict[str, Any]:
        compared = [p for p in self.plans if p.agree is not None]
        diffs = [p.abs_diff for p in compared if p.abs_diff is not None]
        rels = [p.rel_diff for p in compared if p.rel_diff is not None]
        return {"plans": len(self.plans), "compared": len(compared),
                "agree": sum(1 for p in compared if p.agree),
                "same_decision": sum(1 for p in compared if p.same_decision),
                "all_agree": self.all_agree, "reproduced": self.reproduced,
                "max_abs_diff": max(diffs) if diffs else None,
                "max_rel_diff": max(rels) if rels else None,
                "executed_plans": sum(1 for p in self.plans if p.executed),
                "max_executed_online_risk": max((p.online_risk for p in self.plans
                                                 if p.executed and p.online_risk is not None),
                                                default=None)}

    def to_dict(self, states: bool = False) -> dict[str, Any]:
        plans = []
        for p in self.plans:
            d = asdict(p)
            if not states:
                d.pop("states")
            plans.append(d)
        return {"bag": self.bag, "system": self.system, "settings": self.settings,
                "bag_info": self.bag_info, "run": self.run, "summary": self.summary(),
                "plans": plans, "wall_time_s": self.wall_time_s}

    def table(self) -> str:
        def f(v: Any, fmt: str = ".3e") -> str:
            return "n/a" if v is None else format(v, fmt)
        head = (f"{'#':>3} {'kind':<9} {'plan_id':>16} {'t [s]':>7} {'seg':>3} {'exec':>4} "
                f"{'online risk':>11} {'recomputed':>11} {'rel diff':>9} {'agree':>5} "
                f"{'clearance':>9}")
        lines = [head, "-" * len(head)]
        b = self.bag_info
        if b and (not b.get("complete", True) or b.get("undecodable") or b.get("skipped_topics")
                  or b.get("bad_events")):
            lines.insert(0, f"bag {self.bag}: "
                         + ("complete" if b.get("complete", True) else
                            f"cut short or damaged ({b.get('problem') or 'no valid summary'})")
                         + f"; {b.get('messages_read', 0)} messages read"
                         + (f", {b['undecodable']} undecodable skipped"
                            if b.get("undecodable") else "")
                         + "".join(f"; skipped {t}: {why}"
                                   for t, why in b.get("skipped_topics", {}).items())
                         + (f"; {bad_events_text(b)}" if b.get("bad_events") else ""))
        for i, p in enumerate(self.plans):
            clear = p.executed_min_clearance_m if p.executed else p.plan_min_clearance_m
            lines.append(
                f"{i + 1:>3} {p.kind:<9} {p.plan_id:>16} {p.t_s:>7.2f} {p.segments:>3} "
                f"{(str(p.executed_segments) if p.executed else '-'):>4} "
                f"{f(p.online_risk):>11} {f(p.risk if p.valid else None):>11} "
                f"{f(p.rel_diff, '.1e'):>9} "
                f"{('-' if p.agree is None else 'yes' if p.agree else 'NO'):>5} "
                f"{f(clear, '.3f'):>9}")
        r, s = self.run, self.summary()
        lines += ["", f"run: {r['outcome']}; simulated time {f(r['sim_time_s'], '.1f')} s, bag "
                      f"{r['bag_duration_s']:.1f} s; executed path {r['path_length_m']:.2f} m, "
                      f"min clearance {f(r['min_clearance_m'], '.3f')} m, collision "
                      f"{'YES' if r['collision'] else 'no'}, goal "
                      f"{'reached' if r['goal_reached'] else 'not reached'} (final distance "
                      f"{f(r['final_goal_distance_m'], '.3f')} m)",
                  f"recomputed with {self.settings['estimator'] or 'the online estimator'} "
                  f"({self.settings['samples'] or 'online'} samples, seed "
                  f"{self.settings['seed']}): {s['agree']}/{s['compared']} plans agree with the "
                  f"online risk (rtol {self.settings['rtol']:g}, atol {self.settings['atol']:g}),"
                  f" {s['same_decision']}/{s['compared']} the same safe/unsafe decision; "
                  f"max relative difference {f(s['max_rel_diff'], '.2e')}"]
        return "\n".join(lines)


# ----------------------------------------------------------------- evaluation
def _latest_before(items: Sequence[tuple[int, Any]], t: int) -> Any:
    best = None
    for ti, v in items:
        if ti <= t:
            best = v
        else:
            break
    return best


def evaluate_bag(path: str | Path, *, estimator: str | None = None, samples: int | None = None,
                 seed: int = 0, flow: str | None = None, kinds: Iterable[str] = ("safe",
                                                                                 "reference"),
                 rtol: float = 1e-3, atol: float = 1e-9, max_plans: int | None = None,
                 progress: bool = False, namespace: str | None = None) -> BagEvaluation:
    """Recompute and compare every plan's risk (see the module docstring).

    ``namespace``: the robot's namespace in the bag (``r1``); None: found from the bag's
    ``.../scenario`` topic (a bag of several robots needs it)."""
    from density_planner_ros.bag.reader import BagReader
    from density_planner_ros.core.flow import make_flow
    from density_planner_ros.core.risk import make_estimator
    from density_planner_ros.core.scenario import build_scenario

    t_wall = time.perf_counter()
    kinds = tuple(kinds)
    for k in kinds:
        if k not in PLAN_TOPICS:
            raise ConfigError(f"unknown plan kind {k!r}; expected one of {list(PLAN_TOPICS)}")
    reader = BagReader(path)
    t0 = reader.start_time or 0
    try:
        ns = ifc.bag_namespace(reader.topics, namespace)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    full = {rel: ifc.by_name(rel).resolved(ns) for rel in TOPIC_TYPES}  # the bag's names
    relative = {v: k for k, v in full.items()}
    t_scenario, t_estimate, t_odom, t_events, t_tf_static = (full[i.name] for i in (
        ifc.SCENARIO, ifc.STATE_ESTIMATE, ifc.ODOM, ifc.SIM_EVENTS, ifc.TF_STATIC))
    wanted = {t_scenario, t_estimate, t_odom, t_events, t_tf_static} | {
        full[t] for k in kinds for t in PLAN_TOPICS[k]}
    scenarios: list[tuple[int, Any]] = []
    estimates: list[tuple[int, Any]] = []
    odom: list[tuple[int, Any]] = []
    tf_static: list[Any] = []
    events: list[tuple[int, dict]] = []
    raw_events: list[tuple[int, Any]] = []
    plans: dict[str, dict[int, tuple[int, Any]]] = {k: {} for k in kinds}
    reports: dict[str, dict[int, tuple[int, Any]]] = {k: {} for k in kinds}
    n_reports: dict[int, int] = {}
    topic_kind = {full[PLAN_TOPICS[k][0]]: ("plan", k) for k in kinds}
    topic_kind.update({full[PLAN_TOPICS[k][1]]: ("report", k) for k in kinds})
    skipped_topics = {t: f"type {reader.topics[t].msgtype!r}, "
                         f"expected {TOPIC_TYPES[relative[t]]!r}"
                      for t in wanted if t in reader.topics
                      and reader.topics[t].msgtype not in (
                          TOPIC_TYPES[relative[t]], LEGACY_TOPIC_TYPES.get(relative[t]))}
    read = undecodable = bad_events = 0
    first_error = first_bad_event = ""

    def decoded():
        nonlocal read, undecodable, first_error
        for raw in reader.messages([t for t in wanted if t in reader.topics
                                    and t not in skipped_topics]):
            try:
                msg = reader.decoder(raw.channel_id)(raw.data)
            except Exception as exc:  # a corrupt or foreign message: skip it, read on
                undecodable += 1
                first_error = first_error or f"{raw.topic}: {type(exc).__name__}: {exc}"
                continue
            read += 1
            yield raw, msg

    for raw, msg in decoded():
        t = raw.log_time
        if raw.topic == t_scenario:
            scenarios.append((t, msg))
        elif raw.topic == t_estimate:
            estimates.append((stamp_ns(msg.header), msg))
        elif raw.topic == t_odom:
            odom.append((t, msg))
        elif raw.topic == t_tf_static:
            tf_static.append(msg)
        elif raw.topic == t_events:
            raw_events.append((t, msg))          # read once the system is known
        elif raw.topic in topic_kind:
            role, kind = topic_kind[raw.topic]
            if role == "plan":    # the first copy (the replanner's re-sends repeat it)
                plans[kind].setdefault(int(msg.plan_id), (t, msg))
            else:                 # the last report: the estimator re-judges a plan when the
                reports[kind][int(msg.plan_id)] = (t, msg)   # world (/scenario) changes
                n_reports[int(msg.plan_id)] = n_reports.get(int(msg.plan_id), 0) + 1
    scan = reader.scan_result
    bag_info = {"complete": reader.complete,
                "problem": (scan.describe() if scan is not None else "") or
                ("" if reader.complete else "no valid summary"),
                "messages_in_file": reader.message_count, "messages_read": read,
                "undecodable": undecodable, "first_decode_error": first_error,
                "skipped_topics": skipped_topics, "bad_events": bad_events,
                "first_bad_event": first_bad_event}
    if not scenarios:
        what = "" if reader.complete else f" (the bag is cut short or damaged: " \
            f"{bag_info['problem']}; {read} messages read)"
        if t_scenario in skipped_topics:
            what += f" ({t_scenario} has {skipped_topics[t_scenario]})"
        raise ConfigError(f"{path}: no {t_scenario} message: cannot know the obstacles{what}")
    estimates.sort(key=lambda x: x[0])
    system = scenarios[-1][1].system
    config = load_system_config(system)
    p = config.position_dim
    # ---- the events: typed (SimEvent) or, in older bags, JSON text
    #: estimate_id -> (the event, its estimate message): what plans are matched to
    estimate_events: dict[int, tuple[dict, Any]] = {}
    for t, msg in raw_events:
        ev, why, est_msg = parse_sim_event(msg, config)
        if ev is None:       # skipped, counted, the first reason kept (bag_info)
            bad_events += 1
            first_bad_event = first_bad_event or f"at {(t - t0) * 1e-9:.3f} s: {why}"
            continue
        ev["_t"] = t
        events.append((t, ev))
        if est_msg is not None:
            estimate_events[int(ev["estimate_id"])] = (ev, est_msg)
    bag_info.update(bad_events=bad_events, first_bad_event=first_bad_event)

    # ---- what happened
    path_arr = odom_in_frame(odom, tf_static, scenarios[-1][1].header.frame_id, config)
    path_t = np.asarray([(t - t0) * 1e-9 for t, _ in odom])
    obstacles = scenario_obstacles(scenarios[-1][1], config)
    goal = np.asarray(scenarios[-1][1].goal, dtype=float)[:p]
    tol = float(scenarios[-1][1].goal_tolerance)
    final = next((e for _, e in events if e.get("event") in ("goal_reached", "collision")), None)
    pos = path_arr[:, :p] if len(path_arr) else np.zeros((0, p))
    clear = clearance(pos, obstacles) if len(pos) and obstacles else np.zeros((len(pos), 0))
    min_clear = float(np.min(clear)) if clear.size else None
    collided = bool(np.any(inside(pos, obstacles))) if len(pos) and obstacles else False
    final_dist = float(np.linalg.norm(pos[-1] - goal)) if len(pos) else None
    executing = [e for _, e in events if e.get("event") in ("executing", "continued")]
    run = {"outcome": final["event"] if final else "unfinished",
           "goal_reached": bool((final and final["event"] == "goal_reached")
                                or (final_dist is not None and final_dist <= tol)),
           "collision": bool(collided or (final and final["event"] == "collision")),
           "sim_time_s": final.get("sim_time") if final else None,
           "bag_duration_s": reader.duration_s,
           "time_to_outcome_s": (final["_t"] - t0) * 1e-9 if final else None,
           "path_length_m": float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
           if len(pos) > 1 else 0.0,
           "min_clearance_m": min_clear, "final_goal_distance_m": final_dist,
           "goal": goal.tolist(), "goal_tolerance": tol,
           "executed_plans": len(executing), "odom_messages": len(odom),
           "obstacles": [o.to_dict() for o in obstacles]}

    # executed windows of each plan: from its 'executing' (accepted at a hold) or 'continued'
    # (accepted on the move) event to the next plan, hold or finish
    windows: dict[int, list[tuple[int, int, int]]] = {}
    ev_list = [(t, e) for t, e in events]
    starts = ("executing", "continued")
    for i, (t, e) in enumerate(ev_list):
        if e.get("event") not in starts:
            continue
        end = next((t2 for t2, e2 in ev_list[i + 1:] if e2.get("event") in
                    starts + ("holding", "goal_reached", "collision")), None)
        windows.setdefault(int(e["plan_id"]), []).append(
            (t, end if end is not None else 2**63, int(e.get("segments", 0))))

    # ---- recompute
    flows: dict[str, Any] = {}
    estimators: dict[tuple[str, int], Any] = {}
    out: list[PlanEval] = []
    todo = sorted(((t, kind, pid, msg) for kind in kinds
                   for pid, (t, msg) in plans[kind].items()), key=lambda x: x[0])
    if max_plans is not None:
        todo = todo[:max_plans]
    for n, (t, kind, pid, msg) in enumerate(todo):
        rep_t, rep = reports[kind].get(pid, (None, None))
        on_est, _, on_flow = (rep.estimator.partition("/") if rep is not None else ("", "", ""))
        est_name = estimator or on_est or "importance"
        flow_name = flow or on_flow or "network"
        n_samples = int(samples or (rep.samples if rep is not None and rep.samples else 1000))
        threshold = float(rep.threshold) if rep is not None and rep.threshold > 0 else 1e-4
        reason, risk_val, valid, seg_risks, ctime = "", None, False, [], 0.0
        unc_src, unc = "config default", InitialUncertainty.from_config(config)
        mean: list[float] = []
        states = np.zeros((0, config.state_dim))
        try:
            states, controls, L = trajectory_arrays(msg, config)
            plan_stamp = stamp_ns(msg.header)
            before = [(ts, m) for ts, m in estimates if ts <= plan_stamp]
            match = None
            planned_from = getattr(msg, "planned_from", None)
            moving = None
            if planned_from is not None:
                # the estimate the plan was made from, by its id (SimEvent.estimate_id)
                ev_est = estimate_events.get(int(planned_from)) if planned_from else None
                if ev_est is not None:
                    match = ev_est[1]
                    if ev_est[0]["event"] == "segment_start":
                        est = np.asarray(ev_est[0]["estimate"], dtype=float)
                        mean = TrackingSystem(config).error(est, states[0]).tolist()
                        unc_src = "segment-start estimate"
            else:
                # a bag from before planned_from: the estimate whose pose is the plan's start
                for ts, m in reversed(before):
                    if same_state(odometry_state(m, config), states[0]):
                        match = m
                        break
                # a plan prepared on the move starts at the reference of the segment being
                # executed; its uncertainty is the segment-start estimate's, around it
                moving = next((e for te, e in reversed(events) if te <= plan_stamp
                               and e.get("event") == "segment_start"), None)
            if match is None and moving is not None:
                est = np.asarray(moving.get("estimate", ()), dtype=float)
                match = next((m for _, m in reversed(before) if est.shape == (config.state_dim,)
                              and same_state(odometry_state(m, config), est)), None)
                if match is not None:
                    mean = TrackingSystem(config).error(est, states[0]).tolist()
                    unc_src = "segment-start estimate"
            if match is not None:
                unc = odometry_uncertainty(match, config)
                unc_src = "estimate at plan start" if not mean else unc_src
            elif before:
                # as risk_estimator judges a /reference_trajectory: from the latest estimate,
                # its offset from the plan's start the mean of the initial error
                latest = before[-1][1]
                unc = odometry_uncertainty(latest, config)
                mean = TrackingSystem(config).error(odometry_state(latest, config),
                                                    states[0]).tolist()
                unc_src = "latest estimate (its offset the mean)"
            # the world the online report was computed against: the latest before the report
            scen_msg = _latest_before(scenarios, rep_t if rep_t is not None else t) or \
                scenarios[0][1]
            obs = scenario_obstacles(scen_msg, config)
            if flow_name not in flows:
                flows[flow_name] = make_flow(flow_name, config)
            fl = flows[flow_name]
            scenario = build_scenario(config, states[0], controls, L, list(obs),
                                      initial_std=list(unc.std),
                                      disturbance_bounds=list(unc.disturbance_bounds),
                                      initial_mean=mean or None,
                                      threshold=threshold, horizon=fl.horizon)
            key = (est_name, n_samples)
            if key not in estimators:
                estimators[key] = make_estimator(est_name, samples=n_samples, seed=seed)
            res = estimators[key].estimate(scenario, fl)
            valid, reason, ctime = res.valid, res.reason, res.compute_time_s
            risk_val = res.total_risk if res.valid else None
            seg_risks = [float(s.risk) for s in res.segments]
        except (ConfigError, ValueError) as exc:
            reason = str(exc)
        except Exception as exc:  # a malformed recorded message: this plan only
            reason = f"malformed plan: {type(exc).__name__}: {exc}"
        online = float(rep.total_risk) if rep is not None else None
        online_valid = bool(rep.valid) if rep is not None else None
        abs_diff = rel_diff = agree = same = None
        if rep is not None and rep.valid and valid and risk_val is not None:
            abs_diff = abs(risk_val - online)
            rel_diff = abs_diff / max(abs(online), abs(risk_val), 1e-300) if abs_diff else 0.0
            agree = bool(abs_diff <= atol + rtol * max(abs(online), abs(risk_val)))
            same = bool((risk_val <= threshold) == bool(rep.safe))
        elif rep is not None and not rep.valid and str(rep.invalid_kind) != "stale":
            agree = not valid            # both say "cannot estimate"
            same = agree
        # refused online for when it arrived (``stale``): a recomputation cannot reproduce
        # the timing, so the plan is not compared (agree and same stay None)
        wins = windows.get(pid, []) if kind == "safe" else []
        exec_clear, exec_hit, exec_segs = None, False, 0
        for (ta, tb, segs) in wins:
            exec_segs += segs
            sel = [i for i, (to, _) in enumerate(odom) if ta <= to <= tb]
            if sel and obstacles:
                exec_clear = min(exec_clear if exec_clear is not None else math.inf,
                                 float(np.min(clear[sel])))
                exec_hit = exec_hit or bool(np.any(inside(pos[sel], obstacles)))
        plan_clear = float(np.min(clearance(states[:, :p], obstacles))) \
            if len(states) and obstacles else None
        out.append(PlanEval(
            kind, pid, (t - t0) * 1e-9, int(len(np.asarray(msg.controls)) // config.control_dim),
            online_valid, online, bool(rep.safe) if rep is not None else None,
            rep.estimator if rep is not None else "", int(rep.samples) if rep is not None else 0,
            threshold, risk_val, valid, bool(valid and risk_val is not None
                                             and risk_val <= threshold),
            reason, est_name, flow_name, n_samples, seed, ctime, unc_src, list(unc.std),
            list(unc.disturbance_bounds), abs_diff, rel_diff, agree, same, bool(wins), exec_segs,
            exec_clear, exec_hit, plan_clear, n_reports.get(pid, 0), seg_risks,
            [float(s.risk) for s in rep.segments] if rep is not None else [],
            states.tolist()))
        if progress:
            print(f"  plan {n + 1}/{len(todo)} ({kind} {pid}): online "
                  f"{online if online is not None else 'n/a'}, recomputed "
                  f"{risk_val if risk_val is not None else reason}", flush=True)
    settings = {"estimator": estimator, "samples": samples, "seed": seed, "flow": flow,
                "kinds": list(kinds), "rtol": rtol, "atol": atol}
    return BagEvaluation(str(path), system, out, run, settings, time.perf_counter() - t_wall,
                         path_arr, path_t, obstacles, goal.tolist(), tol, bag_info)


# ----------------------------------------------------------------- outputs
def plot_evaluation(ev: BagEvaluation, out: str | Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Circle

    hover = len(ev.goal or []) == 3
    views = [(0, 1, "x [m]", "y [m]")] + ([(0, 2, "x [m]", "z [m]")] if hover else [])
    fig, axes = plt.subplots(1, len(views) + 1, figsize=(6.5 * (len(views) + 1), 5),
                             squeeze=False)
    axes = axes[0]
    risks = [p.risk for p in ev.plans if p.valid and p.risk is not None]
    pos_r = [r for r in risks if r > 0]
    lo = min(pos_r) if pos_r else 1e-8
    hi = max(max(pos_r, default=1e-4), max((p.threshold for p in ev.plans), default=1e-4))
    norm = LogNorm(vmin=min(lo, hi / 10), vmax=hi)
    cmap = plt.get_cmap("plasma")
    for ax, (a, b, la, lb) in zip(axes[:len(views)], views):
        for o in ev.obstacles:
            ax.add_patch(Circle((o.center[a], o.center[b]), o.radius, color="0.4", alpha=0.6, lw=0))
        if ev.goal is not None:
            ax.add_patch(Circle((ev.goal[a], ev.goal[b]), ev.goal_tolerance or 0.0, fill=False,
                                ls="--", color="tab:green", lw=1.5, label="goal region"))
        for p in ev.plans:
            st = np.asarray(p.states)
            if not len(st):
                continue
            r = p.risk if (p.valid and p.risk is not None) else None
            color = "k" if r is None else cmap(norm(max(r, norm.vmin)))
            ax.plot(st[:, a], st[:, b], color=color, lw=1.6 if p.executed else 0.8,
                    ls="-" if p.kind == "safe" else ":", alpha=0.9)
        if len(ev.path):
            ax.plot(ev.path[:, a], ev.path[:, b], color="tab:blue", lw=2.2,
                    label="executed (true robot, /odom)")
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].plot([], [], color="0.3", ls="-", label="verified plans (/safe_trajectory)")
    axes[0].plot([], [], color="0.3", ls=":", label="nominal NLP plans (/reference_trajectory)")
    axes[0].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=2,
                   frameon=False)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes[len(views) - 1], label="recomputed plan risk")
    ax = axes[-1]
    for kind, marker in (("safe", "o"), ("reference", "s")):
        ps = [p for p in ev.plans if p.kind == kind]
        if not ps:
            continue
        t = [p.t_s for p in ps]
        floor = norm.vmin / 10

        def clip(v):
            return max(v, floor) if v is not None else np.nan
        ax.plot(t, [clip(p.online_risk) for p in ps], marker, mfc="none", ms=8,
                label=f"{kind}: online report")
        ax.plot(t, [clip(p.risk if p.valid else None) for p in ps], marker, ms=3.5,
                label=f"{kind}: recomputed")
    if ev.plans:
        ax.axhline(ev.plans[0].threshold, color="tab:red", ls="--", lw=1, label="threshold")
    if ev.run.get("time_to_outcome_s") is not None:
        ax.axvline(ev.run["time_to_outcome_s"], color="tab:green" if ev.run["goal_reached"]
                   else "tab:red", lw=1, label=ev.run["outcome"])
    ax.set_yscale("log")
    ax.set_xlabel("time since the start of the bag [s]")
    ax.set_ylabel(f"plan collision risk (0 drawn at {norm.vmin / 10:.0e})")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    s = ev.summary()
    mc = ev.run["min_clearance_m"]
    fig.suptitle(f"{Path(ev.bag).name} ({ev.system}): {ev.run['outcome']}, {s['plans']} plans, "
                 f"{s['agree']}/{s['compared']} recomputed risks agree; min clearance "
                 f"{mc if mc is not None else float('nan'):.3f} m")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def write_outputs(ev: BagEvaluation, out_dir: str | Path) -> dict[str, str]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(ev.bag).stem
    js = out / f"{stem}_eval.json"
    js.write_text(json.dumps(ev.to_dict(), indent=1, default=_json_default) + "\n")
    png = plot_evaluation(ev, out / f"{stem}_eval.png")
    return {"json": str(js), "png": str(png)}


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)
