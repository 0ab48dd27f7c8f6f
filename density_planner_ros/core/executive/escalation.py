"""How the replanner's retries at one hold escalate (ROS-free; used by
:class:`~density_planner_ros.core.executive.replanner.RecedingHorizon`).

The hold's estimate is fixed and Algorithm 1's runs are deterministic, so a retry that
repeated the last one would fail the same way for as long as the robot holds. With
``escalation_enabled`` each retry after runs that found no safe plan (``infeasible``; a
retry after a service did not answer, ``error``, repeats its stage) goes one stage further:

1. ``configured``: the hold's runs with the configured perturbation search (up to
   ``max_attempts``, each with one segment more, the first from the reference);
2. ``widened``: one run whose first plan is a fresh NLP plan from the hold's estimate with
   the obstacles inflated by ``escalation_inflate`` more (at most a quarter of the
   estimate's clearance, so that the planner's own inflation still leaves the start
   outside them; if that fails, with the real ones), searched on the grid of
   ``escalation_steps`` per side over ``escalation_range_fraction`` of each control's span
   (1: from any control, the whole control range) in order ``nearest``, at most
   ``escalation_candidates`` risk checks per unsafe segment and window;
3. ``sampled k`` (k = 1, 2, ... for every further retry, without end): as ``widened``, but
   the candidates are ``escalation_candidates`` uniform draws over that range seeded with k
   (:class:`~density_planner_ros.core.planning.replan_settings.PerturbationSearch` order
   ``random``): every retry checks other controls, so a safe one within the range that the
   grid misses is drawn in the end.

Each run stays within the algorithm's work limits (``max_risk_calls``, ``max_time``), so a
retry costs at most about ``escalation_candidates`` risk checks per unsafe segment. What is
never changed: the threshold and the risk estimator's draw (a check repeated with another
seed until it passes would turn its confidence bound into a lottery). Holding stays the
answer while no candidate is verified; the stage, the retries and the lowest risk any
candidate of the hold reached are on the executive's diagnostics and in each run's status
(its ``reason`` starts with the stage; its ``attempt`` goes on counting, ``max_attempts``
+ the stage), so a user sees why the robot holds. A new hold (a
new estimate) starts again at ``configured``. When the estimate's own spread reaches into
an obstacle no control is safe at all: only a new estimate (the simulator re-localises a
robot at rest, :mod:`density_planner_ros.core.executive.simulator`) ends that hold.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from density_planner_ros.core.executive.events import HoldKey
from density_planner_ros.core.model.config import SystemConfig
from density_planner_ros.core.model.settings import setting, validate_settings
from density_planner_ros.core.planning.replan_settings import PerturbationSearch
from density_planner_ros.core.world.geometry import Obstacle, clearance


@dataclass(frozen=True)
class HoldEscalation:
    """The settings of the escalation (module doc), the replanner's ``escalation_*``."""

    enabled: bool = setting(True, "Each retry of a hold whose runs found no safe plan goes "
                            "one stage further: configured, widened, sampled 1, 2, ... "
                            "(false: every retry repeats the configured runs)")
    range_fraction: float = setting(1.0, "Perturbation range of the escalated runs "
                                    "(widened, sampled) per control as a fraction of its "
                                    "span; 1: the whole control range from any control",
                                    range=(1e-6, 1.0))
    steps: int = setting(6, "Grid steps per side and control of the widened run (order "
                         "nearest)", range=(1, 50))
    candidates: int = setting(48, "Candidates risk-checked per unsafe segment and window in "
                              "an escalated run (widened: the nearest grid points; sampled: "
                              "seeded uniform draws)", range=(1, 100000))
    inflate: float = setting(0.3, "The escalated runs start from a fresh NLP plan with the "
                             "obstacles inflated by this much more (at most a quarter of "
                             "the estimate's clearance; if that fails, the real obstacles)",
                             unit="m", range=(0.0, 10.0))

    def __post_init__(self) -> None:
        validate_settings(self)

    def run(self, stage: int, search: PerturbationSearch, config: SystemConfig,
            start: np.ndarray, obstacles: Sequence[Obstacle]
            ) -> tuple[PerturbationSearch, float]:
        """The perturbation search (replacing ``search``'s grid) and the first plan's
        extra inflation of the escalated ``stage`` (1: widened, k + 1: sampled k)."""
        out = dataclasses.replace(search, range_fraction=self.range_fraction, ranges=(),
                                  steps=self.steps, max_candidates=self.candidates,
                                  order="nearest" if stage == 1 else "random",
                                  seed=max(stage - 1, 0))
        inflate = float(self.inflate)
        if obstacles:
            p = config.position_dim
            clear = float(clearance(np.asarray(start, float)[None, :p], obstacles)[0])
            inflate = min(inflate, max(0.0, 0.25 * clear))
        return out, inflate


def stage_name(stage: int) -> str:
    """The name of a stage (module doc): configured, widened, sampled 1, sampled 2, ..."""
    return ("configured", "widened")[stage] if stage < 2 else f"sampled {stage - 1}"


class EscalationBook:
    """The stage of the hold being retried, its retries and its lowest candidate risk."""

    def __init__(self) -> None:
        self.key: HoldKey | None = None
        self.stage = 0
        self.lowest: float | None = None

    def of(self, key: HoldKey) -> tuple[int, float | None]:
        """The stage of ``key`` (0 for a hold not seen before) and its lowest risk."""
        return (self.stage, self.lowest) if key == self.key else (0, None)

    def ended(self, key: HoldKey, stage: int, lowest: float | None) -> None:
        """The runs of ``key`` ended without a plan: its retry is at ``stage``."""
        self.key, self.stage, self.lowest = key, stage, lowest

    def diagnostics(self, key: HoldKey | None) -> dict[str, Any]:
        """``hold_stage`` (empty without a hold), ``hold_retries``, ``hold_lowest_risk``."""
        stage, lowest = self.of(key) if key is not None else (0, None)
        return {"hold_stage": "" if key is None else stage_name(stage),
                "hold_retries": stage, "hold_lowest_risk": lowest}
