"""Which holds the replanner has seen and planned, each known by its source (ROS-free).

A hold is a :data:`~density_planner_ros.core.executive.events.HoldKey`: (the simulator's
session, hold_id, estimate_id). It is never compared by magnitude: a restarted simulator
counts holds from 1 again, and one absurd hold_id (2^32-1) must not make every later hold
look old. :class:`HoldBook` remembers when each hold was first seen and which were planned;
the oldest of more than ``keep`` are forgotten (a run has a few dozen; old ones never
return).
"""
from __future__ import annotations

from density_planner_ros.core.executive.events import HoldKey


class HoldBook:
    """First sightings and planned holds, by :data:`HoldKey` (module doc)."""

    def __init__(self, keep: int = 256) -> None:
        self.keep = keep
        self.seen: dict[HoldKey, float] = {}
        self.done: dict[HoldKey, None] = {}     # insertion order: the oldest first
        self.last_done = 0                      # hold_id of the last hold planned

    def see(self, key: HoldKey, when: float) -> None:
        """A holding event of ``key`` arrived at ``when`` (the first one counts)."""
        self.seen.setdefault(key, when)
        self._trim(self.seen)

    def first_seen(self, key: HoldKey, default: float) -> float:
        return self.seen.get(key, default)

    def planned(self, key: HoldKey) -> None:
        """A verified plan was published for ``key``."""
        self.done[key] = None
        self._trim(self.done)
        self.last_done = key[1]

    def is_planned(self, key: HoldKey) -> bool:
        return key in self.done

    def _trim(self, book: dict) -> None:
        while len(book) > self.keep:
            book.pop(next(iter(book)))
