"""Reading a recorded run: the topics bag-eval uses, decoded from the file's own schemas.

Messages are decoded with ``mcap_ros2`` from the schema text in the file only: no ROS
installation and no installed message packages. A cut-short or corrupted bag is read as far
as it is readable (its complete chunks whose CRC holds; see
:mod:`density_planner_ros.bag.reader`); a message that does not decode and a topic of another
type than expected are skipped, and :attr:`BagContents.bag_info` says what was wrong and how
many messages were read.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from density_planner_ros.bag.reader import BagReader
from density_planner_ros.core.executive.events import event_from_msg
from density_planner_ros.core.executive.odometry import (frame_pose, quaternion_yaw,
                                                         states_in_frame, static_frames)
from density_planner_ros.core.model.config import ConfigError, SystemConfig, load_system_config
from density_planner_ros.core.world.geometry import Obstacle
from density_planner_ros.graph import interfaces as ifc   # ROS-free: names only

#: plan kind -> (plan topic, report topic); names relative to the bag's namespace
#: (graph/interfaces.py; :func:`~density_planner_ros.graph.interfaces.bag_namespace`).
PLAN_TOPICS = {"safe": (ifc.SAFE_TRAJECTORY.name, ifc.SAFE_RISK_REPORT.name),
               "reference": (ifc.REFERENCE_TRAJECTORY.name, ifc.RISK_REPORT.name)}
#: The type each topic must have; a topic recorded with another type is skipped.
TOPIC_TYPES = {i.name: i.type for i in (
    ifc.SCENARIO, ifc.STATE_ESTIMATE, ifc.ODOM, ifc.TF_STATIC, ifc.SIM_EVENTS,
    ifc.SAFE_TRAJECTORY, ifc.REFERENCE_TRAJECTORY, ifc.SAFE_RISK_REPORT, ifc.RISK_REPORT)}
#: Types of bags recorded before the typed events, also read (``/sim_events`` as JSON).
LEGACY_TOPIC_TYPES = {ifc.SIM_EVENTS.name: "std_msgs/msg/String"}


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
    :meth:`~density_planner_ros.core.executive.events.SimEventData.to_dict`, plus ``estimate_id``),
    the reason it cannot be used, and the event's estimate (an Odometry-shaped object, or
    None). A SimEvent is validated as the replanner validates it
    (:func:`~density_planner_ros.core.executive.events.event_from_msg`); a std_msgs/String of an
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


@dataclass
class BagContents:
    """What bag-eval reads from one bag, in receive order (log time, ns) unless noted."""

    path: str
    config: SystemConfig
    t0: int                                         #: the bag's start time (ns)
    duration_s: float
    scenarios: list[tuple[int, Any]]
    estimates: list[tuple[int, Any]]                #: by header stamp (ns), sorted
    odom: list[tuple[int, Any]]
    tf_static: list[Any]
    events: list[tuple[int, dict]]                  #: usable /sim_events as dicts
    estimate_events: dict[int, tuple[dict, Any]]    #: estimate_id -> (event, its estimate)
    plans: dict[str, dict[int, tuple[int, Any]]]    #: kind -> plan_id -> first copy
    reports: dict[str, dict[int, tuple[int, Any]]]  #: kind -> plan_id -> last report
    n_reports: dict[int, int]                       #: plan_id -> reports received
    bag_info: dict[str, Any]

    @property
    def system(self) -> str:
        return self.config.system


def read_bag(path: str | Path, kinds: Sequence[str], namespace: str | None = None
             ) -> BagContents:
    """The scenarios, estimates, odometry, TF, events, plans and reports of a bag.

    ``namespace``: the robot's namespace in the bag (``r1``); None: found from the bag's
    ``.../scenario`` topic (a bag of several robots needs it). ConfigError if the bag has
    no scenario (the obstacles cannot be known)."""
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
    counts = {"read": 0, "undecodable": 0, "first_error": ""}
    for raw, msg in _decoded(reader, [t for t in wanted if t in reader.topics
                                      and t not in skipped_topics], counts):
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
                "messages_in_file": reader.message_count, "messages_read": counts["read"],
                "undecodable": counts["undecodable"], "first_decode_error": counts["first_error"],
                "skipped_topics": skipped_topics, "bad_events": 0, "first_bad_event": ""}
    if not scenarios:
        what = "" if reader.complete else f" (the bag is cut short or damaged: " \
            f"{bag_info['problem']}; {counts['read']} messages read)"
        if t_scenario in skipped_topics:
            what += f" ({t_scenario} has {skipped_topics[t_scenario]})"
        raise ConfigError(f"{path}: no {t_scenario} message: cannot know the obstacles{what}")
    estimates.sort(key=lambda x: x[0])
    config = load_system_config(scenarios[-1][1].system)
    events, estimate_events = _events(raw_events, config, t0, bag_info)
    return BagContents(str(path), config, t0, reader.duration_s, scenarios, estimates, odom,
                       tf_static, events, estimate_events, plans, reports, n_reports, bag_info)


def _decoded(reader: BagReader, topics: list[str], counts: dict[str, Any]
             ) -> Iterable[tuple[Any, Any]]:
    """(raw, decoded) messages of ``topics``; one that does not decode (corrupt or foreign)
    is skipped and counted in ``counts`` (``undecodable``, the ``first_error``), the
    others too (``read``)."""
    for raw in reader.messages(topics):
        try:
            msg = reader.decoder(raw.channel_id)(raw.data)
        except Exception as exc:  # a corrupt or foreign message: skip it, read on
            counts["undecodable"] += 1
            counts["first_error"] = counts["first_error"] or \
                f"{raw.topic}: {type(exc).__name__}: {exc}"
            continue
        counts["read"] += 1
        yield raw, msg


def _events(raw_events: list[tuple[int, Any]], config: SystemConfig, t0: int,
            bag_info: dict[str, Any]) -> tuple[list[tuple[int, dict]],
                                                dict[int, tuple[dict, Any]]]:
    """The usable ``/sim_events`` as dicts (typed SimEvent or, in older bags, JSON text),
    and estimate_id -> (event, its estimate); a bad one is skipped and counted in
    ``bag_info`` (``bad_events``, the ``first_bad_event``)."""
    events: list[tuple[int, dict]] = []
    estimate_events: dict[int, tuple[dict, Any]] = {}
    for t, msg in raw_events:
        ev, why, est_msg = parse_sim_event(msg, config)
        if ev is None:       # skipped, counted, the first reason kept (bag_info)
            bag_info["bad_events"] += 1
            bag_info["first_bad_event"] = bag_info["first_bad_event"] or \
                f"at {(t - t0) * 1e-9:.3f} s: {why}"
            continue
        ev["_t"] = t
        events.append((t, ev))
        if est_msg is not None:
            estimate_events[int(ev["estimate_id"])] = (ev, est_msg)
    return events, estimate_events


def latest_before(items: Sequence[tuple[int, Any]], t: int) -> Any:
    """The value of the last (time, value) pair at or before ``t`` (items in time order)."""
    best = None
    for ti, v in items:
        if ti <= t:
            best = v
        else:
            break
    return best
