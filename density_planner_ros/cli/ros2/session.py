"""rclpy for one stand-in call: a hidden node spun by hand, the node-name helpers, and
:func:`run`, which turns every failure into one line on stderr with an exit status."""
from __future__ import annotations

import argparse
import itertools
import math
import os
import re
import sys
import time
from typing import Any, Callable

from density_planner_ros.cli.ros2 import graph_daemon

#: How long a stand-in waits for the node or topic it talks to [s] (without ``--timeout``).
DEFAULT_DISCOVERY_TIMEOUT = 5.0
#: Longest the ``list`` verbs spin for discovery [s] (``--spin-time``).
DEFAULT_SPIN_TIME = 2.0
#: How long the graph must stay the same, once another node is seen, before a ``list``
#: verb answers [s]: on one machine a participant's endpoints follow its discovery within
#: milliseconds, and the participants that were up all answer this one's announcement at
#: once (a busy machine can spread that out: ``--spin-time`` bounds the wait, and
#: ``--spin-time`` with a larger value and a quiet graph still answers early).
SETTLED = 0.25
#: How often the graph is looked at while waiting for it [s].
POLL = 0.02
#: Numbers the hidden nodes of one process (a daemon makes one per call).
_SERIAL = itertools.count()


class ToolError(Exception):
    """A failure reported as one line on stderr with an exit status (default 2)."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(" ".join(str(message).split()))
        self.code = code



# ======================================================================= the graph
class Session:
    """rclpy for one call: a hidden node (``_density_planner_<verb>_<pid>_<n>``, no services
    of its own) on ``ROS_DOMAIN_ID``, spun by hand, closed on exit. In the graph daemon
    (cli/ros2/graph_daemon.py) the node joins the daemon's context, whose participant has
    long seen the graph; in a process of its own the node brings a new context."""

    def __init__(self, verb: str):
        # local: rclpy (argument errors answer without ROS)
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.utilities import get_default_context
        self.rclpy = rclpy
        shared = graph_daemon.shared_context()
        self.owns_context = shared is None
        if shared is None:
            self.context = get_default_context() if not rclpy.ok() else rclpy.Context()
            rclpy.init(args=[sys.argv[0] if sys.argv else "density-planner"],
                       context=self.context)
            self.since = time.monotonic()
        else:
            self.context, self.since = shared
        self.node = None
        self.executor = None
        try:
            # no services of its own: neither parameters nor ~/get_type_description (a
            # service less to create and to announce; about 0.2 s on a busy machine)
            self.node = rclpy.create_node(
                f"_density_planner_{verb}_{os.getpid()}_{next(_SERIAL)}", context=self.context,
                start_parameter_services=False, parameter_overrides=[
                    Parameter("start_type_description_service", value=False)])
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            self.close()
            raise

    def ok(self) -> bool:
        """rclpy is up and the caller is still there (a daemon's caller may hang up)."""
        return self.context.ok() and not graph_daemon.caller_gone()

    def spin_until(self, predicate: Callable[[], bool], timeout: float | None) -> bool:
        """Spin until ``predicate()`` (True), the timeout or a shutdown (False)."""
        # local: rclpy (argument errors answer without ROS)
        from rclpy.executors import ExternalShutdownException
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.ok():
            if predicate():
                return True
            left = POLL if deadline is None else min(POLL, deadline - time.monotonic())
            if left <= 0:
                break
            try:
                self.executor.spin_once(timeout_sec=left)
            except ExternalShutdownException:
                break
        return predicate()

    def settle(self, spin_time: float) -> None:
        """Spin until the graph this node sees has stopped changing: another process's node
        seen and the same node, topic and service names for :data:`SETTLED` s, at most
        ``spin_time`` s -- what ros2cli's ``--spin-time`` waits for discovery, ended as
        soon as discovery is done rather than after a fixed spin. An empty graph (no other
        node) takes the whole ``spin_time``: nothing tells it from one not yet
        discovered. The time counts from the participant's start: a daemon's participant,
        up for longer than ``spin_time``, answers at once (as ``ros2 daemon`` does)."""
        own = re.compile(rf"_density_planner_\w+_{os.getpid()}(_\d+)?")   # this process's

        def snapshot() -> tuple:
            return (tuple(sorted(self.node.get_node_names_and_namespaces())),
                    tuple(sorted((n, tuple(t)) for n, t in self.node.get_topic_names_and_types())),
                    tuple(sorted(n for n, _ in self.node.get_service_names_and_types())))
        deadline = self.since + spin_time
        last, since = snapshot(), time.monotonic()
        while self.ok() and time.monotonic() < deadline:
            self.spin_until(lambda: False, min(POLL, max(0.0, deadline - time.monotonic())))
            now = snapshot()
            if now != last:
                last, since = now, time.monotonic()
            elif (any(not own.fullmatch(n) for n, _ in last[0])
                  and time.monotonic() - since >= SETTLED):
                return

    def wait_types(self, name: str, timeout: float, service: bool = False) -> list[str]:
        """The types of a topic (or a service) once it is on the graph; [] if it is not
        there within ``timeout`` s."""
        listing = (self.node.get_service_names_and_types if service
                   else self.node.get_topic_names_and_types)
        found: list[str] = []

        def seen() -> bool:
            found[:] = [t for n, ts in listing() if n == name for t in ts]
            return bool(found)

        self.spin_until(seen, timeout)
        return found

    def call(self, client: Any, request: Any, timeout: float, what: str) -> Any:
        """One service call: wait for the service, send, spin until the answer."""
        if not self.spin_until(client.service_is_ready, timeout):
            raise ToolError(f"{what} is not available (no server within {timeout:g} s)")
        future = client.call_async(request)
        if not self.spin_until(future.done, timeout):
            future.cancel()
            raise ToolError(f"{what} did not answer within {timeout:g} s")
        if future.exception() is not None:
            raise ToolError(f"{what} failed: {future.exception()}")
        return future.result()

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=1.0)
        if self.node is not None:
            self.node.destroy_node()
        if self.owns_context:
            self.context.try_shutdown()

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def positive(value: float | None, flag: str) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ToolError(f"{flag} must be a finite number > 0, got {value:g}")
    return value

def absolute_node_name(name: str) -> str:
    name = name.strip()
    if not name or name == "/":
        raise ToolError("a node name is required")
    return name if name.startswith("/") else "/" + name


def node_names(node: Any) -> set[str]:
    return {(ns.rstrip("/") + "/" + n) for n, ns in node.get_node_names_and_namespaces()}


# ======================================================================= entry point
def run(label: str, func: Callable[[argparse.Namespace], int], args: argparse.Namespace
        ) -> int:
    """Run one stand-in; every failure is one line ``density-planner LABEL: error: ...``."""
    try:
        return int(func(args) or 0)
    except ToolError as exc:
        stderr_line(f"density-planner {label}: error: {exc}")
        return exc.code
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:            # e.g. ``topic echo /odom | head``
        discard = getattr(sys.stdout, "discard", None)     # the daemon's per-caller output
        try:
            if discard is not None:
                discard()
            else:
                sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except Exception as exc:           # rclpy/DDS failures: one line, not a traceback
        # local: rclpy (argument errors answer without ROS)
        from rclpy.executors import ExternalShutdownException
        if isinstance(exc, ExternalShutdownException):
            return 0
        stderr_line(f"density-planner {label}: error: {type(exc).__name__}: {exc}")
        return 1


def stderr_line(text: str) -> None:
    try:
        print(" ".join(text.split()), file=sys.stderr, flush=True)
    except (BrokenPipeError, OSError):
        pass


