"""lifecycle_manager: brings managed nodes up through their lifecycle, as Nav2's does.

``lifecycle_manager --ros-args --params-file config/nodes/lifecycle_manager.yaml``
(``density_planner_ros.graph.processes.manager_command``: the demo's, in its namespace)

With ``autostart`` it configures, then activates, every node of ``node_names`` in order
(names relative to the manager's namespace: in ``/r1`` it manages ``/r1/risk_estimator``),
over the standard lifecycle services ``<node>/get_state`` and ``<node>/change_state``
(lifecycle_msgs), waiting up to ``transition_timeout`` for each node's services and each
transition. A transition that fails (e.g. configure with a bad checkpoint: the node logs
why and stays unconfigured) stops the bring-up there with one logged line; the nodes
already active stay active. ``/diagnostics`` says each node's state and the outcome.

After the bring-up it watches the nodes every ``check_period`` s (``get_state``, and the
GIDs of the processes serving it in the graph): a restarted node -- a new process, told by
its identity however fast it came back (:class:`~density_planner_ros.core.executive.
lifecycle_manager.RestartWatch`) -- is brought up again at the next check (Nav2's respawn
reconnection). A node whose process stays is left in whatever state someone else put it in
(a deliberate deactivate stays).

:class:`LifecycleClient` is the same logic for any rclpy node (the tests drive
transitions with it).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node

from density_planner_ros.core.executive.lifecycle_manager import RestartWatch
from density_planner_ros.core.model.settings import (diagnostics_setting, setting,
                                                     validate_settings)
from density_planner_ros.graph.processes import MANAGED
from density_planner_ros.nodes.common import Health, declare_settings, run_node, service_servers

#: transition name -> (lifecycle_msgs/Transition id, the state it ends in)
TRANSITIONS = {
    "configure": (Transition.TRANSITION_CONFIGURE, "inactive"),
    "activate": (Transition.TRANSITION_ACTIVATE, "active"),
    "deactivate": (Transition.TRANSITION_DEACTIVATE, "inactive"),
    "cleanup": (Transition.TRANSITION_CLEANUP, "unconfigured"),
}
#: what bring-up does from each state (active: nothing)
BRING_UP = {"unconfigured": ("configure", "activate"), "inactive": ("activate",),
            "active": ()}


def _wait_thread(future: Any, timeout: float) -> bool:
    """Wait for a future that another thread's executor completes."""
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    return done.wait(timeout)


class LifecycleClient:
    """``get_state`` / ``change_state`` of managed nodes, from ``node``.

    ``wait(future, timeout) -> bool`` waits for a reply: by default on a thread event (the
    node is spun by an executor on another thread, as in the manager); a test that spins
    by hand passes its own (e.g. ``lambda f, t: probe.spin_until(f.done, t)``).
    """

    def __init__(self, node: Node, wait: Callable[[Any, float], bool] = _wait_thread,
                 should_stop: Callable[[], bool] = lambda: False) -> None:
        self.node = node
        self.wait = wait
        self.should_stop = should_stop      # ends every wait early (the manager's SIGINT)
        self._clients: dict[str, tuple[Any, Any]] = {}

    def _pair(self, name: str) -> tuple[Any, Any]:
        if name not in self._clients:
            self._clients[name] = (self.node.create_client(GetState, f"{name}/get_state"),
                                   self.node.create_client(ChangeState, f"{name}/change_state"))
        return self._clients[name]

    #: a request without a reply for this long may have lost it [s] (see :meth:`_send`)
    RESEND = 2.0

    def _send(self, client: Any, request: Any, deadline: float) -> Any | None:
        """``request`` sent once the service is there (None if it is not by ``deadline``).

        A reply can be lost: a server that answers before DDS has matched this client's
        reply reader drops it ("failed to send response (timeout): client will not receive
        response" in its log), and the future never completes. So no caller waits on one
        reply for its whole timeout: :meth:`state` asks again every ``RESEND`` s (get_state
        is idempotent), :meth:`change` asks for the state (a transition must be requested
        once)."""
        while not client.service_is_ready():
            if time.monotonic() > deadline or self.should_stop():
                return None
            self.wait(_Never(), min(0.05, max(deadline - time.monotonic(), 0.0)))
        return client.call_async(request)

    def _await(self, future: Any, until: float) -> bool:
        """Wait for ``future`` until ``until`` (monotonic): whether it has its reply."""
        while not future.done():
            left = until - time.monotonic()
            if left <= 0 or self.should_stop():
                return False
            self.wait(future, min(left, 0.1))
        return True

    def state(self, name: str, timeout: float = 10.0) -> str | None:
        """The node's state label (unconfigured, inactive, active, finalized); None when
        it does not answer within ``timeout``."""
        client = self._pair(name)[0]
        deadline = time.monotonic() + timeout
        while not self.should_stop():
            future = self._send(client, GetState.Request(), deadline)
            if future is None:
                return None
            if self._await(future, min(deadline, time.monotonic() + self.RESEND)):
                return future.result().current_state.label
            client.remove_pending_request(future)
            if time.monotonic() >= deadline:
                return None
        return None

    def servers(self, name: str) -> list[str]:
        """The GIDs (hex) of the processes serving ``name``'s ``get_state`` now in the graph:
        the writers of the service's reply topic (one per process; a killed one lingers
        until its DDS lease runs out)."""
        return sorted(service_servers(self.node, f"{name}/get_state"))

    def change(self, name: str, transition: str, timeout: float = 60.0) -> tuple[bool, str]:
        """Run one transition: (succeeded, the state after it or why not)."""
        tid, goal = TRANSITIONS[transition]
        request = ChangeState.Request()
        request.transition.id = tid
        client = self._pair(name)[1]
        deadline = time.monotonic() + timeout
        future = self._send(client, request, deadline)
        if future is None:
            return False, f"{name}: no answer to {transition} within {timeout:g} s"
        servers = set(self.servers(name))
        while not self._await(future, min(deadline, time.monotonic() + self.RESEND)):
            left = deadline - time.monotonic()
            if left <= 0 or self.should_stop():
                client.remove_pending_request(future)
                return False, f"{name}: no answer to {transition} within {timeout:g} s"
            if self.state(name, min(self.RESEND, left)) == goal:
                client.remove_pending_request(future)      # the reply was lost: the node
                return True, goal                          # in the goal state is the answer
            if set(self.servers(name)) - servers:          # restarted meanwhile: no reply
                client.remove_pending_request(future)      # will come from the old one
                return False, f"{name}: a new process appeared during {transition}"
        state = self.state(name, max(1.0, deadline - time.monotonic()))
        if not future.result().success or state != goal:
            return False, f"{name}: {transition} failed (now {state or 'unknown'}; see its log)"
        return True, state

    def bring_up(self, names: Sequence[str], timeout: float = 60.0,
                 log: Callable[[str], None] | None = None) -> tuple[bool, str]:
        """Configure and activate ``names`` in order; stop at the first failure."""
        for name in names:
            state = self.state(name, timeout)
            if state is None:
                return False, f"{name}: no lifecycle services within {timeout:g} s"
            if state not in BRING_UP:
                return False, f"{name} is {state}: it cannot be brought up"
            for transition in BRING_UP[state]:
                ok, what = self.change(name, transition, timeout)
                if not ok:
                    return False, what
                if log is not None:
                    log(f"{name}: {transition} -> {what}")
        return True, "active: " + ", ".join(names)


class _Never:
    """A future that never completes: ``wait`` on it is a sleep that keeps spinning."""

    def add_done_callback(self, _cb: Callable[[Any], None]) -> None:
        pass

    def done(self) -> bool:
        return False


@dataclass(frozen=True)
class LifecycleManagerParameters:
    """Every parameter of the lifecycle manager (all read-only: they shape the bring-up)."""

    node_names: tuple = setting(MANAGED, "Managed nodes, brought up in this order (names "
                                "relative to the manager's namespace)", read_only=True,
                                items=str)
    autostart: bool = setting(True, "Configure and activate the managed nodes at start-up",
                              read_only=True)
    transition_timeout: float = setting(120.0, "Longest wait for a node's lifecycle services "
                                        "and for one transition (configure loads the model) "
                                        "[s]", range=(0.1, 3600.0), read_only=True)
    check_period: float = setting(1.0, "Ask every managed node's state this often after the "
                                  "bring-up, to bring a restarted one up again [s]; 0 = "
                                  "never", range=(0.0, 3600.0), read_only=True)
    diagnostics_period: float = diagnostics_setting()

    def __post_init__(self) -> None:
        validate_settings(self)


#: the node's parameters (config/nodes/lifecycle_manager.yaml: tools/node_params.py)
PARAMETERS = LifecycleManagerParameters


class LifecycleManager(Node):
    def __init__(self) -> None:
        super().__init__("lifecycle_manager")
        p = declare_settings(self, LifecycleManagerParameters())
        self.node_names = list(p.node_names)
        self.autostart, self.transition_timeout = p.autostart, p.transition_timeout
        self.check_period, self.diagnostics_period = p.check_period, p.diagnostics_period
        self.stop = threading.Event()
        self.states: dict[str, str] = {}
        self.outcome = "waiting" if self.autostart else "autostart off"
        self.client = LifecycleClient(self, should_stop=self.stop.is_set)
        self.health = Health(self, "lifecycle", self.diagnostics_period,
                             values=lambda: {"managed_nodes": ",".join(self.node_names),
                                             "bring_up": self.outcome,
                                             **{f"state_{n}": st
                                                for n, st in self.states.items()}},
                             warn=lambda: None if self.outcome.startswith(("active", "waiting",
                                                                          "autostart"))
                             else self.outcome)
        self.worker = None
        if self.autostart:
            self.worker = threading.Thread(target=self._bring_up, name="bring_up",
                                           daemon=True)
            self.worker.start()

    def close(self) -> None:
        """Stop the watch (run_node calls this at SIGINT)."""
        self.stop.set()
        if self.worker is not None:
            self.worker.join(timeout=5.0)

    def _bring_up(self) -> None:
        """The worker: bring every node up, then watch them."""
        watch = RestartWatch(self.node_names)
        ok, what = True, "active: " + ", ".join(self.node_names)
        for name in self.node_names:
            ok, why = self._bring_up_node(watch, name)
            if not ok:
                what = why
                break
        if self.stop.is_set():      # shut down during the bring-up: nothing to report
            return
        self.outcome = what
        if ok:
            self.health.success()
            self.get_logger().info(f"managed nodes {what}")
        else:
            self.get_logger().error(f"bring-up stopped: {what}")
        self._watch(watch)

    def _bring_up_node(self, watch: RestartWatch, name: str,
                       servers: list[str] | None = None) -> tuple[bool, str]:
        """Bring ``name`` up; ``watch`` learns the processes that served it when the
        bring-up began (``servers``, else looked up once it answers): one that appears
        during the bring-up -- the node killed and started again meanwhile, the bring-up
        failing on the new process's state -- is a new process at the next check."""
        if servers is None:
            if self.client.state(name, self.transition_timeout) is None:
                watch.brought_up(name, False)
                return False, f"{name}: no lifecycle services within " \
                              f"{self.transition_timeout:g} s"
            servers = self.client.servers(name)
        ok, what = self.client.bring_up([name], self.transition_timeout,
                                        log=self.get_logger().info)
        now = self.client.servers(name)
        if not ok and set(now) - set(servers):     # restarted during it: the new process now
            self.get_logger().info(f"{name} restarted during its bring-up ({what}): "
                                   "bringing it up")
            return self._bring_up_node(watch, name, now)
        watch.brought_up(name, ok, servers)
        return ok, what

    def _watch(self, watch: RestartWatch) -> None:
        """Bring up again a node that restarted (a new process: ``watch`` decides)."""
        while self.check_period > 0 and not self.stop.wait(self.check_period):
            for name in self.node_names:
                try:
                    # generous: a busy node (a long risk check) answers late, not never
                    state = self.client.state(name, timeout=max(self.check_period, 5.0))
                    servers = self.client.servers(name)
                except Exception as exc:  # the context is shutting down (SIGINT)
                    if self.stop.is_set() or not self.context.ok():
                        return
                    self.get_logger().warning(f"get_state of {name}: {exc}")
                    continue
                self.states[name] = state or "no answer"
                if state is None and not watch.lost(name):
                    self.get_logger().warning(f"{name} does not answer get_state")
                why = watch.observe(name, state, servers)
                if not why:
                    continue
                self.get_logger().info(f"{name} restarted ({why}; now {state}): "
                                       "bringing it up")
                ok, what = self._bring_up_node(watch, name, servers)
                self.outcome = what
                if not ok:
                    self.get_logger().error(f"bring-up stopped: {what}")


def main(args=None) -> int:
    return run_node(LifecycleManager, args)


if __name__ == "__main__":
    raise SystemExit(main())
