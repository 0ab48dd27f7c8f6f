"""The settings of the replanner's receding-horizon executive
(:class:`~density_planner_ros.core.executive.replanner.RecedingHorizon`): the horizon, the
attempts and retries at a hold, the continuation on the move, the re-sends, Algorithm 1's
settings and the escalation of the retries (:mod:`.escalation`). They are the replanner
node's parameters (``nodes/replanner.py``).
"""
from __future__ import annotations

from dataclasses import dataclass

from density_planner_ros.core.executive.escalation import HoldEscalation
from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.model.settings import nested, setting, validate_settings
from density_planner_ros.core.planning.replan_settings import ReplannerSettings


def _node_algorithm() -> ReplannerSettings:
    """Algorithm 1's limits for a robot that waits: fewer NLP solves and less time than
    the offline evaluation allows."""
    return ReplannerSettings(max_nlp_calls=20, max_time_s=120.0)


@dataclass(frozen=True)
class RecedingHorizonSettings:
    """The settings of :class:`~density_planner_ros.core.executive.replanner.RecedingHorizon`
    (the replanner node's parameters)."""

    segments: int = setting(8, "Horizon of the first plan [segments]; later plans use "
                            "segments - executed segments (at least what the goal distance "
                            "needs at 75% of the top speed); 0: from the distance at "
                            "nominal_speed", range=(0, 1000))
    min_segments: int = setting(1, "Shortest plan [segments]", range=(1, 1000))
    max_segments: int = setting(20, "Longest plan [segments]", range=(1, 1000))
    nominal_speed: float = setting(0.75, "Speed that sizes the horizon from the distance to "
                                   "the goal when segments = 0", unit="m/s",
                                   range=(0.01, 100.0))
    steps_per_segment: int = setting(50, "Euler steps per segment", range=(1, 50),
                                     read_only=True)
    goal_tolerance_scale: float = setting(0.5, "Plans must end within this x the "
                                          "scenario's goal_tolerance (also sent to the "
                                          "NLP; Algorithm 1's goal_tolerance)",
                                          range=(0.01, 1.0))
    use_reference: bool = setting(True, "Start Algorithm 1 from a /reference_trajectory "
                                  "planned from the hold's estimate (its planned_from)")
    reference_wait: float = setting(2.0, "At the first hold, wait this long for such a "
                                    "reference before planning one", unit="s",
                                    range=(0.0, 60.0))
    max_attempts: int = setting(3, "Runs per hold (each with one segment more) before "
                                "pausing", range=(1, 100))
    retry_after: float = setting(3.0, "After a hold's runs found no verified plan (e.g. a "
                                 "service was down), try that hold again after this long",
                                 unit="s", range=(0.1, 3600.0))
    continue_on_move: bool = setting(True, "At each segment start, prepare the next plan "
                                     "from the new estimate while the segment runs (false: "
                                     "plan only at holds)")
    continuation_time: float = setting(0.6, "Time budget of one on-the-move run on the "
                                       "executive's clock (the node's: simulated with "
                                       "use_sim_time); keep it below the segment duration",
                                       unit="s", range=(0.05, 3600.0))
    resend_after: float = setting(5.0, "Re-publish the last verified plan if the robot "
                                  "still holds for it after this long", unit="s",
                                  range=(0.1, 3600.0))
    #: Algorithm 1 (threshold, budget, perturbation search, work limits, replan_inflate)
    algorithm: ReplannerSettings = nested(_node_algorithm, "Algorithm 1")
    #: how the retries at a hold escalate (core.executive.escalation)
    escalation: HoldEscalation = nested(HoldEscalation, "retries at a hold",
                                        prefix="escalation_")

    def __post_init__(self) -> None:
        validate_settings(self)
        if not isinstance(self.algorithm, ReplannerSettings):
            raise ConfigError("algorithm must be a ReplannerSettings")
        if not isinstance(self.escalation, HoldEscalation):
            raise ConfigError("escalation must be a HoldEscalation")
        if self.min_segments > self.max_segments:
            raise ConfigError(f"min_segments {self.min_segments} exceeds max_segments "
                              f"{self.max_segments}")

    @property
    def threshold(self) -> float:
        return float(self.algorithm.threshold)
