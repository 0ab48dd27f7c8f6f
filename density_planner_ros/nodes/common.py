"""Shared node plumbing: QoS profiles, typed parameters generated from a node's settings
dataclass (:func:`declare_settings`, :func:`follow_settings`), /diagnostics
(:class:`Health`), the managed nodes' common lifecycle (:class:`ManagedNode`), a clean
main()."""
from __future__ import annotations

import ctypes
import ctypes.util
import faulthandler
import json
import math
import os
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.guard_condition import GuardCondition
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from rclpy.service import Service
from rclpy.subscription import Subscription

from density_planner_ros.bytecode import use_environment_cache
from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.nodes.shutdown_watchdog import ShutdownWatchdog
from density_planner_ros.core.model.settings import (SettingField, settings_fields,
                                               settings_from_values)
from density_planner_ros.graph.interfaces import DIAGNOSTICS, Interface

#: /scenario, /reference_trajectory, /safe_trajectory, /safe_risk_report: a late joiner
#: gets the last message (reliable, transient local, keep last 1).
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /risk_report, /risk_markers: only the newest report matters.
REPORT = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
#: /sim_events, /replanner/status: every event counts and late joiners see the recent ones.
EVENTS = QoSProfile(depth=20, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /state_estimate, /odom: a stream, newest wins (reliable so a held estimate is not lost).
STREAM = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)

#: graph/interfaces.py's QoS keys as rclpy profiles.
QOS_PROFILES: dict[str, QoSProfile] = {
    "latched": LATCHED, "events": EVENTS, "stream": STREAM, "report": REPORT,
    "certified": QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL),
    "service_queue": QoSProfile(depth=200, history=HistoryPolicy.KEEP_LAST,
                                reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.VOLATILE),
    "default": QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE),
}


def qos_of(iface: Interface) -> QoSProfile:
    """The QoS profile an interface of graph/interfaces.py is published / served with."""
    return QOS_PROFILES[iface.qos]


def every_message(qos: QoSProfile, depth: int = 100) -> QoSProfile:
    """``qos`` with a deep reader queue (same history, reliability and durability): for a
    monitor that must see every message. The replanner can publish two plans and reports
    within milliseconds (a hold's plan, then its first continuation), and a depth-1 reader
    on a loaded machine keeps only the second."""
    return QoSProfile(depth=depth, history=qos.history, reliability=qos.reliability,
                      durability=qos.durability)


def publisher(node: Node, iface: Interface, qos: QoSProfile | None = None) -> Any:
    """A publisher of ``iface`` (its name, type and QoS from graph/interfaces.py)."""
    return node.create_publisher(iface.msg_class(), iface.name, qos or qos_of(iface))


def subscription(node: Node, iface: Interface, callback: Callable[..., None],
                 qos: QoSProfile | None = None, **kwargs: Any) -> Any:
    """A subscription of ``iface`` (``qos``: a deeper reader queue, e.g. a monitor's)."""
    return node.create_subscription(iface.msg_class(), iface.name, callback,
                                    qos or qos_of(iface), **kwargs)


def client(node: Node, iface: Interface) -> Any:
    """A service client of ``iface``."""
    return node.create_client(iface.msg_class(), iface.name)


_BIG = 1e12


def service_servers(node: Node, service: str) -> set[str]:
    """The GIDs (hex) of the processes serving ``service`` now in the graph: the writers of
    its reply topic, one per process. A restarted server shows as a new GID (the killed
    one lingers until its DDS lease runs out), which is how a caller tells a restart."""
    name = node.resolve_service_name(service)
    return {bytes(info.endpoint_gid).hex() for info in
            node.get_publishers_info_by_topic(f"rr{name}Reply", no_mangle=True)}


def _declare(node: Node, f: SettingField) -> Any:
    """Declare one scalar setting as a typed parameter with a descriptor (range for
    numbers, choices for strings); its value (a parameter file's, ``-p``) or the default."""
    desc = ParameterDescriptor(name=f.name, description=f.description, read_only=f.read_only)
    low, high = f.low, f.high
    if f.kind is bool:
        desc.type = ParameterType.PARAMETER_BOOL
    elif f.kind is int:
        desc.type = ParameterType.PARAMETER_INTEGER
        desc.integer_range = [IntegerRange(from_value=int(low if low is not None else -2**62),
                                           to_value=int(high if high is not None else 2**62),
                                           step=0)]
    elif f.kind is float:
        desc.type = ParameterType.PARAMETER_DOUBLE
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(low if low is not None else -_BIG),
            to_value=float(high if high is not None else _BIG), step=0.0)]
    else:
        desc.type = ParameterType.PARAMETER_STRING
        if f.choices:
            desc.additional_constraints = "one of: " + ", ".join(f.choices)
    value = node.declare_parameter(f.name, f.default, desc).value
    if f.choices and value not in f.choices:
        raise ConfigError(f"parameter {f.name} must be one of {list(f.choices)}, got {value!r}")
    return value


def declare_settings(node: Node, instance: Any) -> Any:
    """Declare one parameter per setting of the settings dataclass ``instance``
    (``core/model/settings.py``: name, default, range or choices, description and read-only
    flag from the field's metadata; nested settings flattened with their prefix; a tuple
    setting is a double or string array) and return the instance built from the values
    given (parameter files, ``-p``), validated by the dataclass (:class:`ConfigError`)."""
    values: dict[str, Any] = {}
    for f in settings_fields(instance):
        values[f.name] = _declare_array(node, f) if f.kind is tuple else _declare(node, f)
    return settings_from_values(instance, values)


def _declare_array(node: Node, f: SettingField) -> tuple[Any, ...]:
    strings = f.items is str
    desc = ParameterDescriptor(name=f.name, description=f.description,
                               read_only=f.read_only,
                               type=ParameterType.PARAMETER_STRING_ARRAY if strings else
                               ParameterType.PARAMETER_DOUBLE_ARRAY)
    item = str if strings else float
    default = [item(v) for v in f.default] if f.default else (
        Parameter.Type.STRING_ARRAY if strings else Parameter.Type.DOUBLE_ARRAY)
    value = node.declare_parameter(f.name, default, desc).value
    return tuple(item(v) for v in value) if value is not None else ()


def follow_settings(node: Node, current: Callable[[], Any], apply: Callable[[Any], None]
                    ) -> None:
    """Apply accepted changes of the parameters :func:`declare_settings` declared: a set
    is refused (with the dataclass's one-line reason) when the new settings do not
    validate, else ``apply`` gets the new instance. Ranges and read-only flags are
    enforced by the descriptors first."""
    names = {f.name: f for f in settings_fields(current())}
    pending: dict[str, Any] = {}

    def values(params) -> dict[str, Any]:
        out = {}
        for p in params:
            if p.name in names:
                v = p.value
                out[p.name] = tuple(v) if names[p.name].kind is tuple and v is not None else v
        return out

    def check(params) -> SetParametersResult:
        got = values(params)
        if not got:
            return SetParametersResult(successful=True)
        try:
            pending["next"] = settings_from_values(current(), got)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=" ".join(str(exc).split()))
        return SetParametersResult(successful=True)

    def post(params) -> None:
        got = values(params)
        if not got or "next" not in pending:
            return
        apply(pending.pop("next"))
        for name, v in got.items():
            node.get_logger().info(f"parameter {name} = {v!r}")
    node.add_on_set_parameters_callback(check)
    node.add_post_set_parameters_callback(post)


def log_at(node: Node, level: str, text: str) -> None:
    """Log ``text`` at ``level`` (debug, info, warning, else error) for the executives'
    ``log`` callbacks; one call site per severity, since rclpy refuses a severity change
    at a call site."""
    log = node.get_logger()
    if level == "debug":
        log.debug(text)
    elif level == "info":
        log.info(text)
    elif level == "warning":
        log.warning(text)
    else:
        log.error(text)


def when_clock_starts(node: Node, callback: Callable[[], None]) -> None:
    """Run ``callback`` once the node's clock reads a time: at once, or (``use_sim_time``
    before the first /clock has been processed, when the clock reads 0) on the clock's
    first jump. Work that stamps a message or judges a stamp's freshness waits for it: a
    zero "now" would stamp "unstamped" and call every stamped input "from the future"."""
    clock = node.get_clock()
    if clock.now().nanoseconds > 0:
        callback()
        return
    state = {"done": False}

    def post(_jump: Any) -> None:
        if not state["done"] and clock.now().nanoseconds > 0:
            state["done"] = True
            callback()
    handle = clock.create_jump_callback(
        JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None,
                      on_clock_change=True), post_callback=post)
    # rcl keeps only a borrowed pointer to the handle: it must live as long as the clock,
    # or the garbage collector frees it (a cycle through ``post``) and the next /clock
    # update calls into freed memory (seen as segfaults and take_message errors)
    node.__dict__.setdefault("_clock_jump_handles", []).append(handle)


#: refusal kinds counted on /diagnostics as ``refused_<kind>``
REFUSAL_KINDS = ("input", "scenario", "frame", "stale", "start", "size", "busy", "event",
                 "certificate", "inactive")


class Health:
    """What a node says on /diagnostics (diagnostic_msgs/DiagnosticArray, one status named
    ``"<namespace>/<node>: <title>"`` (no namespace: ``"<node>: <title>"``), every
    ``period`` s; 0 = never).

    Keys every node publishes: ``worker_alive`` (the node's worker thread, or the executor
    that publishes this), ``successes``, ``last_success_time`` (s since the epoch),
    ``last_success_age_s``, ``queue_depth`` (work waiting), ``refused_total``,
    ``refused_<kind>`` for every kind of :data:`REFUSAL_KINDS`, ``last_refusal`` (its
    one-line reason), ``stale_inputs`` (refused as stale or from the future),
    ``invalid_inputs`` (refused as malformed, unusable, in another frame, off the estimate,
    uncertified), ``rss_mb``; then the node's own ``values()``. Level ERROR when the worker
    is dead, WARN when something was refused since the last message (or ``warn()`` says
    why), else OK. Thread safe: the replanner's worker counts from its own thread.
    """

    def __init__(self, node: Node, title: str, period: float, *,
                 values: Callable[[], Mapping[str, Any]] | None = None,
                 worker: Callable[[], bool] | None = None,
                 queue: Callable[[], int] | None = None,
                 warn: Callable[[], str | None] | None = None) -> None:
        self.node = node
        # the fully qualified node name without its leading slash: two robots' nodes in
        # namespaces stay apart on the one global /diagnostics
        self.name = f"{node.get_fully_qualified_name().lstrip('/')}: {title}"
        self.values = values
        self.worker = worker
        self.queue = queue
        self.warn = warn
        self.lock = threading.Lock()
        self.refusals: Counter[str] = Counter()
        self.last_refusal = ""
        self.successes = 0
        self.last_success: float | None = None       # time.time()
        self._reported_refusals = 0
        self.pub = publisher(node, DIAGNOSTICS)
        if period > 0:
            node.create_timer(period, self.publish)

    def success(self) -> None:
        with self.lock:
            self.successes += 1
            self.last_success = time.time()

    def refused(self, kind: str, reason: str) -> None:
        """Count one refusal (``kind`` of :data:`REFUSAL_KINDS`) and keep its reason."""
        with self.lock:
            self.refusals[kind if kind in REFUSAL_KINDS else "input"] += 1
            self.last_refusal = " ".join(str(reason).split())[:300]

    def status(self) -> DiagnosticStatus:
        with self.lock:
            refusals, last = dict(self.refusals), self.last_refusal
            successes, last_ok = self.successes, self.last_success
            new = sum(refusals.values()) - self._reported_refusals
            self._reported_refusals += new
        alive = self.worker() if self.worker is not None else True
        level, message = DiagnosticStatus.OK, "ok"
        note = self.warn() if self.warn is not None else None
        if not alive:
            level, message = DiagnosticStatus.ERROR, "worker thread is not running"
        elif new > 0:
            level, message = DiagnosticStatus.WARN, f"{new} refused since the last report: {last}"
        elif note:
            level, message = DiagnosticStatus.WARN, note
        values: dict[str, Any] = {
            "worker_alive": alive, "successes": successes,
            "last_success_time": None if last_ok is None else f"{last_ok:.3f}",
            "last_success_age_s": None if last_ok is None else time.time() - last_ok,
            "queue_depth": self.queue() if self.queue is not None else 0,
            "refused_total": sum(refusals.values()), "last_refusal": last,
            "stale_inputs": refusals.get("stale", 0),
            "invalid_inputs": sum(v for k, v in refusals.items()
                                  if k not in ("stale", "busy", "size", "inactive"))}
        values.update({f"refused_{k}": refusals.get(k, 0) for k in REFUSAL_KINDS})
        values["rss_mb"] = rss_mb()
        if self.values is not None:
            values.update(self.values())
        status = DiagnosticStatus(level=level, name=self.name, message=message,
                                  hardware_id=getattr(self.node, "system_name", ""))
        status.values = [KeyValue(key=k, value=_diag_text(v)) for k, v in values.items()]
        return status

    def publish(self) -> None:
        out = DiagnosticArray(status=[self.status()])
        out.header.stamp = self.node.get_clock().now().to_msg()
        try:
            self.pub.publish(out)
        except Exception:  # the context is shutting down
            pass


def _diag_text(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def rss_mb() -> float | None:
    """Resident memory of this process [MB] (Linux /proc; None elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return None


class MemoryRelease:
    """Hands the heap's free pages back to the OS (glibc ``malloc_trim``) at most once per
    ``period`` seconds, called after each piece of work.

    A checker that runs for hours allocates and frees numpy temporaries of 0.1-1 MB per
    check; glibc's dynamic mmap threshold moves such sizes onto the heap after the first
    frees, where freed pages stay resident, so the process's RSS settles tens of MB above
    its working set, by an amount that depends on the order of allocations (the 50 Hz load
    test measured 336 -> 390 MB over a minute without trimming, 335 -> 362 MB with it;
    1.6 ms a trim). Not a leak, but indistinguishable from one on ``/diagnostics``
    (``rss_mb``). A no-op where libc has no ``malloc_trim``."""

    def __init__(self, period: float = 1.0) -> None:
        self.period = period
        self._last = -math.inf
        try:
            self._trim = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
        except (OSError, AttributeError):
            self._trim = None

    def after_work(self) -> None:
        now = time.monotonic()
        if self._trim is not None and now - self._last >= self.period:
            self._last = now
            self._trim(0)


class ManagedNode(LifecycleNode):
    """A managed (lifecycle) node as Nav2's servers are (risk_estimator, path_monitor): it
    starts unconfigured; the subclass's ``on_configure`` loads what it needs and adds the
    interfaces it creates to ``self.entities`` (on failure it returns
    :meth:`configure_failed`: one logged line, the node stays unconfigured and alive, and
    configure may be tried again); ``on_activate`` sets ``active``. Deactivate stops the
    serving (``active`` false: the subclass refuses with :meth:`not_active_reason`);
    cleanup, shutdown, an error and SIGINT (``close``) destroy ``entities`` and call
    :meth:`released`, which drops the subclass's model and inputs."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.lifecycle_state = "unconfigured"
        self.active = False
        self.entities: list[Any] = []       # what on_configure / on_activate create

    def configure_failed(self, exc: BaseException) -> TransitionCallbackReturn:
        """Log why configure failed (one line), release what it made, stay unconfigured."""
        self._release()
        self.get_logger().error("configure failed, staying unconfigured: " + " ".join(
            f"{type(exc).__name__}: {exc}".split()))
        return TransitionCallbackReturn.FAILURE

    def not_active_reason(self, what: str = "the plan") -> str:
        """The one-line reason of a refusal while the node is not active."""
        return (f"{self.get_fully_qualified_name()} is not active (lifecycle state "
                f"{self.lifecycle_state}): {what} was not checked")

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.lifecycle_state = "inactive"
        self.get_logger().info("inactive: requests are refused, no reports")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info("cleaned up: unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.lifecycle_state = "finalized"
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def close(self) -> None:
        """run_node's end (SIGINT): release as on_shutdown does."""
        self._release()

    def released(self) -> None:
        """Drop the subclass's model and inputs (after its interfaces are destroyed)."""

    def _release(self) -> None:
        """Destroy every interface of ``entities``, then :meth:`released`."""
        self.active = False
        self.lifecycle_state = "unconfigured"
        destroy = {Publisher: self.destroy_publisher, Subscription: self.destroy_subscription,
                   Service: self.destroy_service, GuardCondition: self.destroy_guard_condition}
        for entity in self.entities:
            try:
                destroy[next(k for k in destroy if isinstance(entity, k))](entity)
            except Exception:  # the context is already gone (SIGINT)
                pass
        self.entities = []
        self.released()


def event_json(kind: str, **fields: Any) -> str:
    """One /sim_events or status payload (std_msgs/String holding one JSON object)."""
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if hasattr(v, "tolist"):
            return v.tolist()
        return v
    return json.dumps({"event": kind, **{k: clean(v) for k, v in fields.items()}})


def node_usage(factory: Callable[[], Node]) -> str:
    """``--help`` of a node executable: how to run it and its module's description."""
    module = sys.modules.get(getattr(factory, "__module__", ""), None)
    name = Path(getattr(module, "__file__", None) or "node").stem
    doc = (module.__doc__ or "").strip() if module is not None else ""
    return (f"usage: {name} [--ros-args [-p NAME:=VALUE] [--params-file FILE] [-r OLD:=NEW]]\n"
            f"       (ros2 run density_planner_ros {name} --ros-args ...; parameters: "
            f"config/nodes/{name}.yaml, docs/nodes.md 'Node parameters')\n\n{doc}")


def _context_goes_down(wait: float = 2.0) -> bool:
    """Whether the default context is shut down, or is within ``wait`` s (the signal
    thread that shuts it down may still be running when the executor raises)."""
    end = time.monotonic() + wait
    while rclpy.ok():
        if time.monotonic() >= end:
            return False
        time.sleep(0.01)
    return True


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """rclpy.init, build the node, spin it on this thread until SIGINT/SIGTERM, clean up
    (``-h`` / ``--help`` before ``--ros-args``: print :func:`node_usage` and exit 0).

    The node may define ``close()`` (stop and join its worker threads); it runs after
    spinning ends and before ``rclpy.shutdown()``. Configuration errors exit with 2.
    """
    use_environment_cache()       # torch and the rest a node imports at configure
    argv = list(args) if args is not None else sys.argv
    user = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "-h" in user or "--help" in user:
        print(node_usage(factory))
        return 0
    # rclpy's SIGINT/SIGTERM handlers end the spin, but not while the signals are blocked,
    # and a blocked mask is inherited across exec from whatever started the node
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    # SIGUSR1 prints every thread's stack to the log: where a node that does not end waits
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=argv)
    watchdog = ShutdownWatchdog(Path(argv[0]).stem or "node")
    node = None
    code = 0
    try:
        node = factory()
        watchdog.name = node.get_name()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            executor.spin()
        finally:
            executor.shutdown(timeout_sec=1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        name = node.get_name() if node is not None else Path(sys.argv[0]).stem or "node"
        print(f"[{name}] configuration error: {exc}", file=sys.stderr)
        code = 2
    except Exception:
        # SIGINT/SIGTERM shut the context down from rclpy's signal thread; a callback that
        # was publishing, or the executor taking a message, at that moment raises (its
        # handle is already invalid) -- sometimes before the context reads "not ok". That is
        # the shutdown racing the executor, not a failure: exit 0. Any other error propagates.
        if not _context_goes_down():
            raise
    finally:
        watchdog.arm(code)              # the teardown below ends the process within its grace
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
