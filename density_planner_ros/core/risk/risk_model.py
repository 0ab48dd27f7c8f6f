"""The flow model and the estimator of a risk-checking node (risk_estimator, path_monitor):
their settings, declared once, and one way to build them from those.

:class:`RiskModelSettings` is the settings dataclass both nodes nest in their parameters;
:func:`make_risk_model` builds the flow model and the estimator from it (a
:class:`ConfigError` with one line for a bad checkpoint, flow or setting).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from density_planner_ros.core.density.flow import make_flow
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.model.defaults import (DEFAULT_SAMPLES, DEFAULT_THRESHOLD,
                                                     MAX_SAMPLES, MIN_SAMPLES)
from density_planner_ros.core.model.names import DEFAULT_ESTIMATOR, ESTIMATOR_NAMES, FLOWS
from density_planner_ros.core.model.settings import setting, validate_settings
from density_planner_ros.core.risk import AUTO, make_estimator
from density_planner_ros.core.risk.result import DEFAULT_CONFIDENCE


@dataclass(frozen=True)
class RiskModelSettings:
    """Checkpoint, flow, estimator and its sampling, threshold and bounds."""

    checkpoint: str = setting("", "Flow checkpoint (.pt); empty: the shipped checkpoint of "
                              "the chosen flow", read_only=True)
    flow: str = setting("network", "Flow model: network (shipped all-steps checkpoint), "
                        "paper-network (the paper's time-input network) or exact (the true "
                        "closed loop, for validation)", choices=FLOWS, read_only=True)
    estimator: str = setting("", f"Risk estimator; empty = the core default "
                             f"({DEFAULT_ESTIMATOR})",
                             choices=("",) + tuple(sorted(ESTIMATOR_NAMES)), read_only=True)
    samples: int = setting(DEFAULT_SAMPLES, "Initial samples pushed through the flow per "
                           "estimate (importance, monte_carlo: more than 16384 are counted "
                           "on every core the process may use)",
                           range=(MIN_SAMPLES, MAX_SAMPLES), read_only=True)
    hull_samples: int = setting(20000, "Points drawn inside the reachable hull per step "
                                "(barycentric, nearest)", range=(100, MAX_SAMPLES),
                                read_only=True)
    seed: int = setting(0, "Seed of the estimator's sampling", range=(0, 2**31 - 1),
                        read_only=True)
    threshold: float = setting(DEFAULT_THRESHOLD, "Plan risk threshold gamma: safe when the "
                               "upper bound of the Eq. 3 risk <= gamma", range=(0.0, 1.0))
    confidence: float = setting(DEFAULT_CONFIDENCE, "Confidence of the one-sided upper "
                                "bounds that safety is decided on", range=(0.5, 0.999999),
                                read_only=True)
    model_margin: str = setting("auto", "Obstacle inflation for the flow model's position "
                                "error: auto (the checkpoint's calibrated per-step bound; 0 "
                                "for the exact flow) or metres as text, e.g. '0.005'",
                                read_only=True)
    resimulate: bool = setting(True, "Point estimates of the samples inside an inflated "
                               "obstacle from the true closed loop (importance, monte_carlo; "
                               "the network screens, the model decides); the bounds hold "
                               "either way", read_only=True)

    def __post_init__(self) -> None:
        # model_margin's text is read by make_risk_model: a bad one fails a managed node's
        # configure transition (one line), not its construction
        validate_settings(self)

    @property
    def estimator_name(self) -> str:
        """The estimator used: ``estimator``, or the core default when it is empty."""
        return self.estimator or DEFAULT_ESTIMATOR


def make_risk_model(settings: RiskModelSettings, config: SystemConfig) -> tuple[Any, Any]:
    """(flow model, estimator) of ``settings`` for the robot of ``config``."""
    flow = make_flow(settings.flow, config, settings.checkpoint or None)
    try:
        margin = (settings.model_margin if settings.model_margin == AUTO
                  else float(settings.model_margin))
        estimator = make_estimator(settings.estimator_name, samples=settings.samples,
                                   seed=settings.seed, hull_samples=settings.hull_samples,
                                   model_margin=margin, confidence=settings.confidence,
                                   resimulate=settings.resimulate)
    except ValueError as exc:
        raise ConfigError(f"parameter model_margin/confidence: {exc}") from exc
    return flow, estimator
