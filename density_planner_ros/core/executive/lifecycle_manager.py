"""The lifecycle manager's restart decision, without ROS (``nodes/lifecycle_manager.py``).

After the bring-up the manager asks every managed node its state each ``check_period``,
and looks up which processes serve its ``get_state`` (the GIDs of the service's reply
writers in the ROS graph). :class:`RestartWatch` turns those observations into "bring it
up again" -- by the identity of the process, not by the order of what was seen:

* **a new process**: a server GID never seen for that node before (the old one may linger
  in the graph until its DDS lease runs out: a restart is told by the new GID, however fast
  it came back, even when no ``get_state`` ever went unanswered);
* **back after silence**: the node answers again after a check it did not answer;
* **unconfigured again without identity**: when the graph names no server (an RMW that
  does not report GIDs), a node the manager had brought up that is unconfigured again is
  taken as restarted -- without identity a restart and a deliberate cleanup look alike.

A node that keeps the same process and answers is left in whatever state someone else
put it in: a deliberate deactivate (or, with identity known, cleanup) stays.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable


@dataclass
class _Seen:
    instances: set[str] = field(default_factory=set)   # every server GID seen for the node
    lost: bool = False            # the last check went unanswered
    pending: str = ""             # a restart noticed, not yet acted on (it did not answer)
    up: bool = False              # the manager's last bring-up of it succeeded


class RestartWatch:
    """Per managed node: has it restarted since it was last brought up (module doc)?"""

    def __init__(self, names: Iterable[str]) -> None:
        self._nodes = {name: _Seen() for name in names}

    def lost(self, name: str) -> bool:
        """Whether the last check of ``name`` went unanswered."""
        return self._nodes[name].lost

    def observe(self, name: str, state: str | None, instances: Iterable[str] = ()) -> str:
        """One check of ``name``: its state label (None: no answer) and the GIDs of its
        ``get_state`` servers now in the graph. Returns why it must be brought up again
        ("" when it must not, or cannot yet: a restart noticed while the node does not
        answer is kept until it does)."""
        s = self._nodes[name]
        now = {str(i) for i in instances}
        new = now - s.instances
        if s.instances and new:
            s.pending = s.pending or f"a new process (get_state server {min(new)[:16]})"
        s.instances |= now
        if state is None:
            s.lost = True
            return ""
        if s.lost:
            s.lost = False
            s.pending = s.pending or "it answers again after a check it did not answer"
        if not s.pending and s.up and state == "unconfigured" and not s.instances:
            s.pending = "unconfigured again (no server identity in the graph)"
        why, s.pending = s.pending, ""
        return why

    def brought_up(self, name: str, ok: bool, instances: Iterable[str] = ()) -> None:
        """The outcome of a bring-up of ``name`` and the servers there when it began (not
        new processes; one that appeared during it is new at the next check, so a node
        restarted in the middle of its bring-up is brought up again). The
        unconfigured-again rule applies only to a node that was brought up."""
        s = self._nodes[name]
        s.up = bool(ok)
        s.instances |= {str(i) for i in instances}
