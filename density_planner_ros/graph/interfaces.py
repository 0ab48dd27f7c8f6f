"""Every topic and service of the graph, in one table: name, type, QoS, who publishes /
subscribes (serves / calls), what it carries.

The nodes, the demo monitor (``demo/closed_loop.py``), the mcap recorder, bag-eval, replay and the
CLI tools take names from here instead of string literals, and ``tools/readme_tables.py``
writes the topic table of docs/nodes.md from it, so a name, a type or a QoS changes in one
place.

Names are **relative** (``scenario``, ``estimate_risk``, ``replanner/status``): a node
started in namespace ``/r1`` uses ``/r1/scenario``, so several robots share one ROS domain
by namespace (``density-planner demo --namespace r1``, launch argument ``namespace``).
Global (absolute) are only the names ROS convention keeps global: ``/diagnostics`` (one
aggregator for the whole system; a status names its node with its namespace),
``/clock``, and ``/tf`` / ``/tf_static`` (tf2's default). The bringup remaps ``/tf``,
``/tf_static`` and ``/clock`` into the namespace when one is given
(:data:`Interface.remap_in_namespace`: ``-r /tf:=tf``, as Nav2 does for TF): every
namespaced robot has its own simulator, so its own frames and its own simulated time.

A bag recorded in a namespace holds the resolved names (``/r1/scenario``); bag-eval and
replay find the namespace from the bag's ``.../scenario`` topic (:func:`bag_namespace`).

This module imports no ROS package (bag-eval uses it without a ROS installation); the QoS
keys map to rclpy profiles in :data:`density_planner_ros.nodes.common.QOS_PROFILES`.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Iterable

#: QoS keys of :attr:`Interface.qos` and what they mean (the wording of docs/nodes.md).
QOS_TEXT = {
    "latched": "latched: reliable, transient local, keep last 1",
    "events": "reliable, transient local, keep last 20",
    "certified": "reliable, transient local, keep last 10 (a viewer or recorder that "
                 "discovers a restarted replanner late still gets its first plans)",
    "stream": "reliable, volatile, keep last 5",
    "report": "reliable, volatile, keep last 1",
    "service_queue": "reliable, keep last `service_queue_depth` (200)",
    "default": "default (reliable, volatile, keep last 10)",
}


@dataclass(frozen=True)
class Interface:
    """One topic or service of the graph."""

    name: str                       # relative, or absolute where ROS keeps it global
    kind: str                       # "topic" | "service"
    type: str                       # "pkg/msg/Type" | "pkg/srv/Type"
    qos: str                        # a key of QOS_TEXT
    publishers: tuple[str, ...]     # topic: publishers; service: servers
    subscribers: tuple[str, ...]    # topic: subscribers; service: clients
    description: str
    #: a global name the bringup remaps into the node's namespace when one is given
    remap_in_namespace: bool = False

    @property
    def latched(self) -> bool:
        """Transient local: a late joiner (the recorder, a viewer) gets the last messages."""
        return self.qos in ("latched", "events", "certified")

    def resolved(self, namespace: str = "") -> str:
        """The fully qualified name a robot in ``namespace`` (``"r1"``, ``"/r1"``; empty:
        the root) uses, with the bringup's remappings: a relative name, or a global one
        that is :attr:`remap_in_namespace`, resolves into it."""
        ns = normalize_namespace(namespace)
        if self.remap_in_namespace and ns:
            return ns + self.name
        return resolve(self.name, ns)

    def msg_class(self) -> Any:
        """The installed Python class of :attr:`type` (needs the ROS packages)."""
        pkg, ns, typ = self.type.split("/")
        return getattr(importlib.import_module(f"{pkg}.{ns}"), typ)


def _topic(name: str, type_: str, qos: str, pubs: Iterable[str], subs: Iterable[str],
           text: str, **kw: Any) -> Interface:
    return Interface(name, "topic", type_, qos, tuple(pubs), tuple(subs), text, **kw)


def _service(name: str, type_: str, qos: str, servers: Iterable[str], clients: Iterable[str],
             text: str) -> Interface:
    return Interface(name, "service", type_, qos, tuple(servers), tuple(clients), text)


SCENARIO = _topic(
    "scenario", "density_planner_msgs/msg/Scenario", "latched", ["simulator"],
    ["reference_planner", "risk_estimator", "replanner"],
    "The world: system, obstacles, start, goal and tolerance, threshold")
STATE_ESTIMATE = _topic(
    "state_estimate", "nav_msgs/msg/Odometry", "stream", ["simulator"],
    ["reference_planner", "risk_estimator"],
    "The state estimate; pose covariance = its uncertainty (the initial uncertainty at "
    "start-up)")
ODOM = _topic(
    "odom", "nav_msgs/msg/Odometry", "stream", ["simulator"], ["demo_monitor"],
    "The true state of the simulated robot (its ground truth), in frame `odom`, child "
    "`base_link`")
TF = _topic(
    "/tf", "tf2_msgs/msg/TFMessage", "stream", ["simulator"],
    ["rviz / foxglove", "path_monitor"],
    "`odom -> base_link`: the state estimate (what the robot believes), at `publish_rate`",
    remap_in_namespace=True)
TF_STATIC = _topic(
    "/tf_static", "tf2_msgs/msg/TFMessage", "latched", ["simulator"],
    ["rviz / foxglove", "path_monitor"],
    "`map -> odom`: identity (the simulated localisation is absolute and does not drift)",
    remap_in_namespace=True)
CLOCK = _topic(
    "/clock", "rosgraph_msgs/msg/Clock", "stream", ["simulator"],
    ["every node with use_sim_time"],
    "Simulated time (starts at the wall-clock time of the simulator's start-up, runs at "
    "`rate` simulated s per wall s); every stamp of the simulator is on it",
    remap_in_namespace=True)    # each namespaced robot has its own simulator, so its own time
SIM_EVENTS = _topic(
    "sim_events", "density_planner_msgs/msg/SimEvent", "events", ["simulator"],
    ["reference_planner", "replanner", "grid_navigator", "demo_monitor"],
    "Execution events (holding, executing, segment_start, continued, segment_done, "
    "goal_reached, collision, plan_rejected) with hold / plan ids and the estimate")
REFERENCE_TRAJECTORY = _topic(
    "reference_trajectory", "density_planner_msgs/msg/ReferenceTrajectory", "latched",
    ["reference_planner"], ["risk_estimator", "replanner", "demo_monitor"],
    "The NLP's nominal plan (`planned_from`: the estimate it starts from)")
REFERENCE_PATH = _topic(
    "reference_path", "nav_msgs/msg/Path", "latched", ["reference_planner"],
    ["rviz / foxglove"], "reference_trajectory's states as a Path (same stamp and frame)")
RISK_REPORT = _topic(
    "risk_report", "density_planner_msgs/msg/RiskReport", "report", ["risk_estimator"],
    ["demo_monitor"], "The risk of the latest reference_trajectory (same `plan_id`)")
RISK_MARKERS = _topic(
    "risk_markers", "visualization_msgs/msg/MarkerArray", "latched", ["risk_estimator"],
    ["rviz / foxglove"],
    "Obstacles, the reference coloured by segment safety, the reachable set by density "
    "(latched: a viewer opened later sees the last check)")
SAFE_TRAJECTORY = _topic(
    "safe_trajectory", "density_planner_msgs/msg/ReferenceTrajectory", "certified",
    ["replanner", "grid_navigator"], ["simulator", "demo_monitor"], "Verified plans only")
SAFE_PATH = _topic(
    "safe_path", "nav_msgs/msg/Path", "certified", ["replanner", "grid_navigator"],
    ["rviz / foxglove"],
    "safe_trajectory's states as a Path (same stamp and frame)")
SAFE_RISK_REPORT = _topic(
    "safe_risk_report", "density_planner_msgs/msg/RiskReport", "certified",
    ["replanner", "grid_navigator"],
    ["simulator", "demo_monitor"],
    "The RiskReport of the safe trajectory (same `plan_id`; `reason`: Algorithm 1's summary)")
REPLANNER_STATUS = _topic(
    "replanner/status", "density_planner_msgs/msg/ReplanStatus", "events", ["replanner"],
    ["demo_monitor"], "One per Algorithm 1 run, with the risk before and after the repair")
DIAGNOSTICS = _topic(
    "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "report", ["every node"],
    ["demo_monitor", "monitors, rqt_robot_monitor"],
    "One status per node (`<namespace>/<node>: <title>`): worker alive, last success, "
    "queue depth, refusals by reason, stale / invalid inputs, RSS and the node's own values")
ESTIMATE_RISK = _service(
    "estimate_risk", "density_planner_msgs/srv/EstimateRisk", "service_queue",
    ["risk_estimator"], ["replanner"],
    "The risk of a trajectory from a given initial state and obstacles (advertised once "
    "the model is loaded and warm; refused while the node is not active)")
PLAN_REFERENCE = _service(
    "plan_reference", "density_planner_msgs/srv/PlanReference", "default",
    ["reference_planner"], ["replanner"], "A CasADi NLP plan from a start to a goal")
# the path monitor (nodes/path_monitor.py): Nav2's names by default, each a parameter
NAV2_PLAN = _topic(
    "plan", "nav_msgs/msg/Path", "stream", ["nav2 planner_server, any planner"],
    ["path_monitor"], "Paths to check (parameter `path_topic`); stamps increasing: their "
    "timing, all equal: the speed profile")
NAV2_COSTMAP = _topic(
    "global_costmap/costmap", "nav_msgs/msg/OccupancyGrid", "latched",
    ["nav2 costmap_2d, map_server"], ["path_monitor"],
    "The occupancy grid paths are checked against (parameter `costmap_topic`; Nav2's "
    "values: 100 lethal, 99 inscribed, -1 unknown)")
NAV2_POSE = _topic(
    "amcl_pose", "geometry_msgs/msg/PoseWithCovarianceStamped", "stream",
    ["nav2 amcl, any localisation"], ["path_monitor"],
    "The localisation estimate; its covariance is the initial uncertainty (parameter "
    "`pose_topic`; empty: the config's default uncertainty from the path's first pose)")
PATH_RISK = _topic(
    "path_risk", "density_planner_msgs/msg/RiskReport", "report", ["path_monitor"],
    ["a behaviour tree, a controller"],
    "The risk of every path on `plan` against the grid (`plan_id` numbers the checks)")
PATH_REFERENCE = _topic(
    "path_risk/reference", "density_planner_msgs/msg/ReferenceTrajectory", "report",
    ["path_monitor"], ["rviz / foxglove"],
    "The reference each checked path was turned into ((v, omega) per segment, its rollout)")
PATH_RISK_MARKERS = _topic(
    "path_risk/markers", "visualization_msgs/msg/MarkerArray", "latched", ["path_monitor"],
    ["rviz / foxglove"], "The checked reference coloured by segment safety, the reachable "
    "set by density")
MAP = _topic(
    "map", "nav_msgs/msg/OccupancyGrid", "latched", ["grid_navigator", "path_monitor"],
    ["path_monitor (costmap_topic)", "rviz / foxglove"],
    "The office demo's occupancy grid, or the path monitor's map file (parameter `map`), as "
    "map_server publishes a map")
NAVIGATOR_STATUS = _topic(
    "grid_navigator/status", "density_planner_msgs/msg/ReplanStatus", "events",
    ["grid_navigator"], ["demo_monitor"],
    "One per hold of the office demo: paths tried (the repair), first and executed bounds")
CHECK_PATH = _service(
    "check_path", "density_planner_msgs/srv/CheckPath", "service_queue", ["path_monitor"],
    ["a behaviour tree, a controller", "grid_navigator"],
    "Is this nav_msgs/Path safe? The same check as a path on `plan`")


def _lifecycle_services(node: str) -> tuple[Interface, Interface]:
    """The standard services of a managed node (rclpy.lifecycle), ``<node>/change_state``
    and ``<node>/get_state``; the lifecycle manager calls them."""
    return (_service(f"{node}/change_state", "lifecycle_msgs/srv/ChangeState", "default",
                     [node], ["lifecycle_manager"],
                     "Lifecycle transition (configure, activate, deactivate, cleanup, "
                     "shutdown)"),
            _service(f"{node}/get_state", "lifecycle_msgs/srv/GetState", "default",
                     [node], ["lifecycle_manager"],
                     "Lifecycle state (unconfigured, inactive, active, finalized)"))


CHANGE_STATE, GET_STATE = _lifecycle_services("risk_estimator")
PATH_MONITOR_CHANGE_STATE, PATH_MONITOR_GET_STATE = _lifecycle_services("path_monitor")

#: Every interface, in the order of docs/nodes.md's table.
INTERFACES: tuple[Interface, ...] = (
    SCENARIO, STATE_ESTIMATE, ODOM, TF, TF_STATIC, CLOCK, SIM_EVENTS, REFERENCE_TRAJECTORY,
    REFERENCE_PATH, RISK_REPORT, RISK_MARKERS, SAFE_TRAJECTORY, SAFE_PATH, SAFE_RISK_REPORT,
    REPLANNER_STATUS, DIAGNOSTICS, ESTIMATE_RISK, PLAN_REFERENCE, CHANGE_STATE, GET_STATE,
    NAV2_PLAN, NAV2_COSTMAP, NAV2_POSE, PATH_RISK, PATH_REFERENCE, PATH_RISK_MARKERS,
    CHECK_PATH, MAP, NAVIGATOR_STATUS, PATH_MONITOR_CHANGE_STATE, PATH_MONITOR_GET_STATE)
TOPICS: tuple[Interface, ...] = tuple(i for i in INTERFACES if i.kind == "topic")
SERVICES: tuple[Interface, ...] = tuple(i for i in INTERFACES if i.kind == "service")


def by_name(name: str) -> Interface:
    """The interface called ``name`` (as in the table: relative, or absolute if global)."""
    for i in INTERFACES:
        if i.name == name:
            return i
    raise KeyError(f"no interface {name!r}; known: {[i.name for i in INTERFACES]}")


def normalize_namespace(namespace: str) -> str:
    """``"r1"``, ``"/r1/"`` -> ``"/r1"``; empty or ``"/"`` -> ``""`` (the root)."""
    ns = "/".join(p for p in str(namespace or "").strip().split("/") if p)
    return "/" + ns if ns else ""


def resolve(name: str, namespace: str = "") -> str:
    """A relative name resolved in ``namespace``; an absolute name stays as it is."""
    if name.startswith("/"):
        return name
    return f"{normalize_namespace(namespace)}/{name}"


def bag_namespace(topics: Iterable[str], namespace: str | None = None) -> str:
    """The namespace a bag was recorded in, from its topic names.

    ``namespace`` given: that one (normalized). Otherwise the prefix of the bag's
    ``.../scenario`` topic (every run publishes one); none: the root. Raises ValueError
    when the bag holds several (two robots recorded together): the caller must choose.
    """
    if namespace is not None:
        return normalize_namespace(namespace)
    leaf = "/" + SCENARIO.name
    found = sorted({t[:-len(leaf)] for t in topics if t.endswith(leaf)})
    if len(found) > 1:
        shown = ", ".join(n or "/" for n in found)
        raise ValueError(f"the bag holds the topics of several namespaces ({shown}): "
                         f"choose one with --namespace")
    return found[0] if found else ""
