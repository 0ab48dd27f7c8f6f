"""The flow model and estimator parameters that every risk-checking node declares
(risk_estimator, path_monitor): one declaration, one way to build them.

:func:`declare_risk_model` declares the parameters and sets the node attributes of the
same names (``flow_kind`` for ``flow``, ``estimator_name`` for ``estimator``), so
:func:`~density_planner_ros.nodes.common.follow_parameters` updates the run-time ones
(``threshold``); :func:`make_risk_model` builds the flow model and the estimator from them
(a :class:`ConfigError` with one line for a bad checkpoint, flow or setting).
"""
from __future__ import annotations

from typing import Any

from rclpy.node import Node

from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.density.flow import FLOWS, make_flow
from density_planner_ros.core.risk import AUTO, DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from density_planner_ros.nodes.common import declare


def declare_risk_model(node: Node) -> None:
    """Declare checkpoint, flow, estimator, samples, hull_samples, seed, threshold,
    confidence, model_margin and resimulate on ``node`` and set its attributes from them."""
    node.checkpoint = declare(node, "checkpoint", "", "Flow checkpoint (.pt); empty: the "
                              "shipped checkpoint of the chosen flow", read_only=True)
    node.flow_kind = declare(node, "flow", "network", "Flow model: network (shipped "
                             "all-steps checkpoint), paper-network (the paper's time-input "
                             "network) or exact (the true closed loop, for validation)",
                             choices=FLOWS, read_only=True)
    node.estimator_name = declare(node, "estimator", "", "Risk estimator; empty = the core "
                                  f"default ({DEFAULT_ESTIMATOR})",
                                  choices=("",) + tuple(sorted(ESTIMATORS)),
                                  read_only=True) or DEFAULT_ESTIMATOR
    node.samples = declare(node, "samples", 1000, "Initial samples pushed through the flow "
                           "per estimate (importance, monte_carlo: more than 16384 are "
                           "counted on every core the process may use)", low=10,
                           high=10_000_000, read_only=True)
    node.hull_samples = declare(node, "hull_samples", 20000, "Points drawn inside the "
                                "reachable hull per step (barycentric, nearest)", low=100,
                                high=10_000_000, read_only=True)
    node.seed = declare(node, "seed", 0, "Seed of the estimator's sampling", low=0,
                        high=2**31 - 1, read_only=True)
    node.threshold = declare(node, "threshold", 1e-4, "Plan risk threshold gamma: safe when "
                             "the upper bound of the Eq. 3 risk <= gamma", low=0.0, high=1.0)
    node.confidence = declare(node, "confidence", 0.95, "Confidence of the one-sided upper "
                              "bounds that safety is decided on", low=0.5, high=0.999999,
                              read_only=True)
    node.model_margin = declare(node, "model_margin", "auto", "Obstacle inflation for the "
                                "flow model's position error: auto (the checkpoint's "
                                "calibrated per-step bound; 0 for the exact flow) or metres "
                                "as text, e.g. '0.005'", read_only=True)
    node.resimulate = declare(node, "resimulate", True, "Point estimates of the samples "
                              "inside an inflated obstacle from the true closed loop "
                              "(importance, monte_carlo; the network screens, the model "
                              "decides); the bounds hold either way", read_only=True)


def make_risk_model(node: Any, config: SystemConfig) -> tuple[Any, Any]:
    """(flow model, estimator) of the parameters :func:`declare_risk_model` declared."""
    flow = make_flow(node.flow_kind, config, node.checkpoint or None)
    try:
        margin = node.model_margin if node.model_margin == AUTO else float(node.model_margin)
        estimator = make_estimator(node.estimator_name, samples=node.samples, seed=node.seed,
                                   hull_samples=node.hull_samples, model_margin=margin,
                                   confidence=node.confidence, resimulate=node.resimulate)
    except ValueError as exc:
        raise ConfigError(f"parameter model_margin/confidence: {exc}") from exc
    return flow, estimator
