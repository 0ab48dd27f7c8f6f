"""The risk estimator's checks of its inputs, and the estimate itself (no ROS here).

:class:`RiskChecker` is what ``nodes/risk_estimator.py`` runs for every reference it is
sent (topic or service): the node turns messages into the plain inputs below (a message
it cannot read becomes an input whose ``problem`` says why) and publishes what the checker
returns. The checker holds the node's world (the latest usable ``/scenario``) and judges a
plan in the order a reason names the first problem:

1. the plan's content: readable, at most ``max_segments`` segments, segments no longer
   than the flow horizon, states that are the Euler rollout of the controls (every
   coordinate, the heading modulo 2 pi);
2. the world: a check on the node's world while the latest /scenario was unusable (or
   none arrived) is refused with that reason -- never judged on an older world;
3. the size: more than ``max_pairs`` segments x obstacles;
4. the frames: every input in ``frame_id`` (empty = ``frame_id``);
5. the start: the plan must start within ``start_tolerance`` / ``start_heading_tolerance``
   of the state it is judged from;
6. the stamps (``max_age``, ``future_tolerance``): the start's, then the plan's;
7. the scenario (core.world.scenario.build_scenario's limits) and the initial support,
   every sample of which some model must follow (the network inside its training box,
   the robot's closed loop beyond it up to its max_initial_std);

then the estimate, whose exceptions become an invalid result. Every refusal is an
invalid result (never safe) with a one-line reason, counted through ``on_refused(kind,
reason)`` (kinds of ``nodes/common.py`` ``REFUSAL_KINDS``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from density_planner_ros.core.executive.certificate import (frame_problem, one_line,
                                                            stamp_problem_ns, start_problem)
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.model.settings import (future_tolerance_setting, max_age_setting,
                                                     setting, validate_settings)
from density_planner_ros.core.model.systems import TrackingSystem, wrap_angle
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.risk.base import check_support
from density_planner_ros.core.risk.result import EstimateInvalid, RiskResult, invalid_result
from density_planner_ros.core.risk.risk_model import RiskModelSettings
from density_planner_ros.core.world.geometry import Obstacle
from density_planner_ros.core.world.scenario import (MAX_SEGMENT_OBSTACLES, RiskScenario,
                                                     build_scenario)

#: largest |rollout - states| a plan may show (an Euler rollout recomputed in float64)
ROLLOUT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class RiskEstimatorSettings:
    """What the risk estimator accepts for a check (node parameters)."""

    max_segments: int = setting(200, "Longest trajectory accepted [segments]",
                                range=(1, 1000))
    frame_id: str = setting("map", "Frame of reports and markers; every input (plan, "
                            "scenario, state estimate, initial state) must be in it (an "
                            "empty frame_id counts as this one)")
    max_pairs: int = setting(2000, "Most segments x obstacles of one check (service and "
                             "topic); more are refused at once with one line: it bounds the "
                             "time one check holds the node", range=(1, MAX_SEGMENT_OBSTACLES))
    start_tolerance: float = setting(0.5, "A plan must start within this distance of the "
                                     "state it is judged from (the latest /state_estimate; a "
                                     "request's initial_state) [m]", range=(0.0, 1e4))
    start_heading_tolerance: float = setting(0.5, "... and within this heading of it [rad]",
                                             range=(0.0, math.pi))
    max_age: float = max_age_setting()
    future_tolerance: float = future_tolerance_setting()

    def __post_init__(self) -> None:
        validate_settings(self)


@dataclass(frozen=True)
class TrajectoryInput:
    """A ReferenceTrajectory as plain data: ``states`` (N*L+1, n) and ``controls`` (N, m)
    as ``nodes/conversions.trajectory_from_msg`` validated them, or ``problem`` (why the
    message could not be read; the arrays are then None)."""

    states: np.ndarray | None
    controls: np.ndarray | None
    steps_per_segment: int
    frame_id: str = ""
    stamp_ns: int = 0
    received_ns: int | None = None      #: when it arrived (an unstamped plan's age)
    problem: str = ""


@dataclass(frozen=True)
class StartInput:
    """The state a plan is judged from: the latest state estimate (topic) or a request's
    initial state (service). ``name`` names it in frame and stamp reasons, ``source`` in
    the start rule's reason."""

    pose: np.ndarray
    uncertainty: InitialUncertainty
    name: str
    source: str
    frame_id: str = ""
    stamp_ns: int = 0
    received_ns: int | None = None


@dataclass(frozen=True)
class WorldInput:
    """A /scenario as plain data: its obstacles, or ``problem`` (why they could not be
    read)."""

    system: str
    frame_id: str
    obstacles: tuple[Obstacle, ...] = ()
    problem: str = ""


class _Refusal(ConfigError):
    """A refused check, with its /diagnostics kind."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind


class RiskChecker:
    """The checks and the estimate of one risk estimator (module doc).

    ``clock() -> ns`` is the node's clock (stamps are judged against it); ``settings`` and
    ``model`` may be replaced at run time (the node's parameters: the threshold is
    ``model.threshold``)."""

    def __init__(self, config: SystemConfig, settings: RiskEstimatorSettings,
                 model: RiskModelSettings, flow: Any, estimator: Any,
                 clock: Callable[[], int],
                 on_refused: Callable[[str, str], None] = lambda kind, reason: None) -> None:
        self.config, self.settings, self.model = config, settings, model
        self.flow, self.estimator = flow, estimator
        self.system = TrackingSystem(config)
        self.clock = clock
        self.on_refused = on_refused
        self.world: tuple[Obstacle, ...] | None = None
        self.world_frame = ""
        self.world_problem: str | None = None      # why the latest /scenario is unusable
        #: the scenario of the last check that reached the estimator (for the markers)
        self.last_scenario: RiskScenario | None = None

    @property
    def threshold(self) -> float:
        return float(self.model.threshold)

    # ------------------------------------------------------------------ results
    def invalid(self, reason: str, kind: str = "input") -> RiskResult:
        """An invalid result of this node's estimator (nothing counted)."""
        return invalid_result(reason, self.threshold, self.model.estimator_name,
                              self.model.samples, kind=kind)

    def refuse(self, kind: str, reason: str) -> RiskResult:
        """Count a refusal of ``kind`` and give its invalid result; a stamp refused for
        its age says when the check ran, not what the plan holds (invalid kind
        ``stale``), a node not active judged nothing (``unavailable``: a caller retries
        later rather than taking it for an unsafe plan), every other refusal is about the
        input."""
        self.on_refused(kind, reason)
        return self.invalid(reason, {"stale": "stale", "inactive": "unavailable"}.get(
            kind, "input"))

    # ------------------------------------------------------------------ world
    def set_world(self, world: WorldInput) -> str | None:
        """A usable world replaces the obstacles; an unusable one (another system or
        frame, a bad obstacle, too many) drops them, and until a usable one arrives every
        check on the node's world is refused with the reason. Returns that reason."""
        if world.system != self.config.system:
            why: str | None = (f"scenario is for system {world.system!r}, this node runs "
                               f"{self.config.system!r}")
        else:
            why = (frame_problem({"scenario": world.frame_id}, self.settings.frame_id)
                   or world.problem or None)
        if why:
            self.world, self.world_problem = None, one_line(why)
            self.on_refused("scenario", f"unusable /scenario: {why}")
            return why
        self.world, self.world_problem = tuple(world.obstacles), None
        self.world_frame = world.frame_id
        return None

    # ------------------------------------------------------------------ checks
    def warm_up(self) -> None:
        """One estimate of a short plan beside an obstacle: loads, traces and caches it
        all; an invalid result (e.g. no calibrated margin: every report would be
        invalid) is a :class:`ConfigError`."""
        cfg = self.config
        start = np.zeros(cfg.state_dim)
        u = np.asarray(cfg.control_low) + 0.5 * (np.asarray(cfg.control_high)
                                                 - np.asarray(cfg.control_low))
        ref = self.system.reference_rollout(start, u[None], 10)
        center = ref[-1, :cfg.position_dim].copy()
        center[1] += 0.25
        scenario = build_scenario(cfg, start, u[None], 10, [Obstacle(tuple(center), 0.1)],
                                  threshold=self.threshold)
        result = self.estimator.estimate(scenario, self.flow)
        if not result.valid:
            raise ConfigError(f"the warm-up estimate is invalid: {result.reason}")

    def check(self, plan: TrajectoryInput, start: StartInput | None = None,
              obstacles: Sequence[Obstacle] | None = None) -> RiskResult:
        """The risk of ``plan`` from ``start`` (None: the config's default uncertainty
        around the plan's first state) among ``obstacles`` (None: the node's world), or
        the first problem found (module doc)."""
        self.last_scenario = None
        try:
            scenario = self._scenario(plan, start, obstacles)
        except ConfigError as exc:
            return self.refuse(getattr(exc, "kind", "input"), str(exc))
        try:
            result = self.estimator.estimate(scenario, self.flow)
        except Exception as exc:  # the node keeps running whatever the estimator does
            result = self.invalid(f"estimator error: {type(exc).__name__}: {exc}")
        self.last_scenario = scenario
        return result

    def _scenario(self, plan: TrajectoryInput, start: StartInput | None,
                  obstacles: Sequence[Obstacle] | None) -> RiskScenario:
        """The scenario of a check that passes every rule; else raises the first
        problem (:class:`ConfigError`; a :class:`_Refusal` carries its kind)."""
        s = self.settings
        if plan.problem or plan.states is None or plan.controls is None:
            raise ConfigError(plan.problem or "the trajectory could not be read")
        states, controls, L = plan.states, plan.controls, int(plan.steps_per_segment)
        self._check_content(states, controls, L)
        frames = {"plan": plan.frame_id}
        if start is not None:
            frames[start.name] = start.frame_id
        if obstacles is None:
            if self.world is None:
                raise _Refusal("scenario", f"the latest /scenario is unusable: "
                               f"{self.world_problem}" if self.world_problem else
                               "no obstacles: no /scenario received and the request does not "
                               "carry obstacles")
            obstacles = self.world
            frames["scenario"] = self.world_frame
        pairs = controls.shape[0] * len(obstacles)
        if pairs > s.max_pairs:
            raise _Refusal("size", f"too large a check: {controls.shape[0]} segments x "
                           f"{len(obstacles)} obstacles = {pairs} segment-obstacle pairs "
                           f"exceed max_pairs {s.max_pairs}")
        why = frame_problem(frames, s.frame_id)
        if why:
            raise _Refusal("frame", why)
        mean = None
        now = self.clock()
        stamps = [(plan.stamp_ns, plan.received_ns, "plan")]
        if start is not None:
            why = start_problem("plan", states[0], start.pose, self.config.position_dim,
                                s.start_tolerance, s.start_heading_tolerance, start.source)
            if why:
                raise _Refusal("start", why)
            mean = self.system.error(np.asarray(start.pose, dtype=float), states[0])
            stamps.insert(0, (start.stamp_ns, start.received_ns, start.name))
        for stamp_ns, received_ns, what in stamps:
            why = stamp_problem_ns(what, stamp_ns, now, s.max_age, s.future_tolerance,
                                   received_ns)
            if why:
                raise _Refusal("stale", why)
        unc = start.uncertainty if start is not None else InitialUncertainty.from_config(
            self.config)
        scenario = build_scenario(self.config, states[0], controls, L, list(obstacles),
                                  initial_std=list(unc.std),
                                  disturbance_bounds=list(unc.disturbance_bounds),
                                  initial_mean=None if mean is None else list(mean),
                                  threshold=self.threshold, horizon=self.flow.horizon)
        if obstacles:
            self._check_initial_domain(scenario)
        return scenario

    def _check_content(self, states: np.ndarray, controls: np.ndarray, L: int) -> None:
        """At most ``max_segments`` segments no longer than the flow horizon, and states
        that are the Euler rollout of the controls."""
        if controls.shape[0] > self.settings.max_segments:
            raise ConfigError(f"{controls.shape[0]} segments exceed max_segments "
                              f"{self.settings.max_segments}")
        if L > self.flow.horizon:
            raise ConfigError(f"steps_per_segment {L} exceeds the flow horizon "
                              f"{self.flow.horizon}")
        rollout = self.system.reference_rollout(states[0], controls, L)
        diff = rollout - states
        diff[:, -1] = wrap_angle(diff[:, -1])           # the heading modulo 2 pi
        gap = float(np.max(np.abs(diff)))
        if not gap <= ROLLOUT_TOLERANCE:  # also a NaN gap (an overflowing rollout)
            k, c = np.unravel_index(int(np.nanargmax(np.abs(diff))) if np.any(
                np.isfinite(diff)) else 0, diff.shape)
            heading = c == diff.shape[1] - 1
            raise ConfigError(f"states are not the Euler rollout of the controls (state "
                              f"{k}: {'heading' if heading else f'coordinate {c}'} off by "
                              f"{gap:.3g} {'rad' if heading else 'm'})")

    def _check_initial_domain(self, scenario: RiskScenario) -> None:
        """Some model must follow every sample of the initial support (mean +- cut x std,
        the disturbance bounds): the network inside its training box, the robot's closed
        loop beyond it up to its max_initial_std (core.risk.base.check_support). Checked
        here too, so that no estimator can skip samples as unknown and call the plan safe
        (with an obstacle in the world), and the refusal is the input's."""
        try:
            check_support(scenario, self.flow, self.estimator.follows_outside)
        except EstimateInvalid as exc:
            raise ConfigError(str(exc)) from None
        why = self.flow.domain_violation(
            np.zeros((0, scenario.config.error_dim)),
            np.asarray(scenario.uncertainty.disturbance_bounds, dtype=float)[None],
            scenario.controls[0])
        if why:
            raise ConfigError(why[1])
