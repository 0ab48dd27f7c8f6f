"""Recomputing a recorded plan's risk from what the bag holds (the module docstring of
:mod:`density_planner_ros.analysis.bag_eval` lists where each input comes from)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from density_planner_ros.analysis.bag_eval.reading import (BagContents, latest_before,
                                                           odometry_state, scenario_obstacles,
                                                           stamp_ns, trajectory_arrays)
from density_planner_ros.core.executive.odometry import odometry_uncertainty
from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES, DEFAULT_THRESHOLD
from density_planner_ros.core.model.systems import TrackingSystem, same_state
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.world.scenario import build_scenario


@dataclass
class Recomputation:
    """One plan's risk recomputed offline, and the inputs it was computed from."""

    estimator: str
    flow: str
    samples: int
    threshold: float
    risk: float | None = None        #: total risk, None unless valid
    valid: bool = False
    safe: bool = False               #: the estimator's verdict (on its upper bound)
    reason: str = ""
    compute_time_s: float = 0.0
    uncertainty_source: str = "config default"
    uncertainty: InitialUncertainty | None = None
    segment_risks: list[float] = field(default_factory=list)
    states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


def plan_uncertainty(contents: BagContents, msg: Any, states: np.ndarray
                     ) -> tuple[InitialUncertainty | None, list[float], str]:
    """(uncertainty, mean initial error, where they came from) of the estimate the plan was
    made from; (None, [], ...) when the bag holds no estimate before the plan."""
    config, events = contents.config, contents.events
    system = TrackingSystem(config)
    plan_stamp = stamp_ns(msg.header)
    before = [(ts, m) for ts, m in contents.estimates if ts <= plan_stamp]
    match, mean, source, moving = None, [], "config default", None
    planned_from = getattr(msg, "planned_from", None)
    if planned_from is not None:
        # the estimate the plan was made from, by its id (SimEvent.estimate_id)
        ev_est = contents.estimate_events.get(int(planned_from)) if planned_from else None
        if ev_est is not None:
            match = ev_est[1]
            if ev_est[0]["event"] == "segment_start":
                est = np.asarray(ev_est[0]["estimate"], dtype=float)
                mean = system.error(est, states[0]).tolist()
                source = "segment-start estimate"
    else:
        # a bag from before planned_from: the estimate whose pose is the plan's start
        for _, m in reversed(before):
            if same_state(odometry_state(m, config), states[0]):
                match = m
                break
        # a plan prepared on the move starts at the reference of the segment being
        # executed; its uncertainty is the segment-start estimate's, around it
        moving = next((e for te, e in reversed(events) if te <= plan_stamp
                       and e.get("event") == "segment_start"), None)
    if match is None and moving is not None:
        est = np.asarray(moving.get("estimate", ()), dtype=float)
        match = next((m for _, m in reversed(before) if est.shape == (config.state_dim,)
                      and same_state(odometry_state(m, config), est)), None)
        if match is not None:
            mean = system.error(est, states[0]).tolist()
            source = "segment-start estimate"
    if match is not None:
        return (odometry_uncertainty(match, config), mean,
                "estimate at plan start" if not mean else source)
    if before:
        # as risk_estimator judges a /reference_trajectory: from the latest estimate, its
        # offset from the plan's start the mean of the initial error
        latest = before[-1][1]
        return (odometry_uncertainty(latest, config),
                system.error(odometry_state(latest, config), states[0]).tolist(),
                "latest estimate (its offset the mean)")
    return None, [], source


class Recomputer:
    """Recomputes plans with the online (or overriding) estimator settings, keeping one flow
    model and one estimator per setting across the plans of a bag."""

    def __init__(self, contents: BagContents, estimator: str | None, samples: int | None,
                 flow: str | None, seed: int):
        self.contents = contents
        self.estimator, self.samples, self.flow, self.seed = estimator, samples, flow, seed
        self._flows: dict[str, Any] = {}
        self._estimators: dict[tuple[str, int], Any] = {}

    def __call__(self, t: int, msg: Any, report: tuple[int | None, Any]) -> Recomputation:
        """The plan ``msg`` received at ``t`` with its last online ``report`` (time, message)."""
        # local: torch (flow map, risk estimators)
        from density_planner_ros.core.density.flow import make_flow
        from density_planner_ros.core.risk import make_estimator
        config = self.contents.config
        rep_t, rep = report
        on_est, _, on_flow = (rep.estimator.partition("/") if rep is not None else ("", "", ""))
        out = Recomputation(
            estimator=self.estimator or on_est or "importance",
            flow=self.flow or on_flow or "network",
            samples=int(self.samples or (rep.samples if rep is not None and rep.samples
                                         else DEFAULT_SAMPLES)),
            threshold=(float(rep.threshold) if rep is not None and rep.threshold > 0
                       else DEFAULT_THRESHOLD),
            uncertainty=InitialUncertainty.from_config(config),
            states=np.zeros((0, config.state_dim)))
        try:
            out.states, controls, L = trajectory_arrays(msg, config)
            unc, mean, source = plan_uncertainty(self.contents, msg, out.states)
            if unc is not None:
                out.uncertainty, out.uncertainty_source = unc, source
            # the world the online report was computed against: the latest before the report
            scen_msg = latest_before(self.contents.scenarios, rep_t if rep_t is not None
                                     else t) or self.contents.scenarios[0][1]
            obs = scenario_obstacles(scen_msg, config)
            if out.flow not in self._flows:
                self._flows[out.flow] = make_flow(out.flow, config)
            fl = self._flows[out.flow]
            u = out.uncertainty
            scenario = build_scenario(config, out.states[0], controls, L, list(obs),
                                      initial_std=list(u.std),
                                      disturbance_bounds=list(u.disturbance_bounds),
                                      initial_mean=mean or None,
                                      threshold=out.threshold, horizon=fl.horizon)
            key = (out.estimator, out.samples)
            if key not in self._estimators:
                self._estimators[key] = make_estimator(out.estimator, samples=out.samples,
                                                       seed=self.seed)
            res = self._estimators[key].estimate(scenario, fl)
            out.valid, out.reason, out.compute_time_s = res.valid, res.reason, res.compute_time_s
            out.safe = bool(res.valid and res.safe)
            out.risk = res.total_risk if res.valid else None
            out.segment_risks = [float(s.risk) for s in res.segments]
        except (ConfigError, ValueError) as exc:
            out.reason = str(exc)
        except Exception as exc:  # a malformed recorded message: this plan only
            out.reason = f"malformed plan: {type(exc).__name__}: {exc}"
        return out
