"""The paper's NLP reference planner (Appendix C), solved with CasADi ``Opti`` + ipopt.

A plan is ``N`` segments of ``L`` forward-Euler steps, each with one constant control
``u_j``. The decision variables are the controls, every Euler state (multiple
shooting: the ``N*L`` dynamics steps are equality constraints, which keeps the
problem well conditioned over long horizons) and one slack ``gamma_{i,k}`` per
obstacle and step::

    min   sum_{i,k} gamma_{i,k}^2 + w_u sum_j ||u_j||^2
    s.t.  q_0 = start,   q_{k+1} = q_k + dt f(q_k, u_j)   (k in segment j)
          ||p_T - p_goal||^2 <= goal_tolerance^2,   u_min <= u_j <= u_max
          ||p_k - c_i||^2 + gamma_{i,k}^2 >= r_i^2    for k = 0..T

The paper pins the final state exactly (``q_T = q_dest``); as its Sec. 3.3 suggests
for feasibility, we relax the goal to a region (only the position is constrained), and the slacks turn
collision avoidance into a soft constraint, so the NLP stays feasible in cluttered
scenes and the replanner (Algorithm 1) decides safety afterwards. A plan with
positive slack is therefore a valid, converged plan that is *not* collision-free
with respect to the NLP's own obstacles: :attr:`PlanResult.collision_free` says so.

The returned states are always the exact Euler rollout of the returned (in-bounds)
controls, computed with :meth:`TrackingSystem.reference_rollout`, and the goal and
slack checks are evaluated on those states, so ``success`` is a statement about what
is handed to the tracker, not about the solver's slightly inexact iterate.
"""
from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, replace
from typing import Any, Sequence

import casadi as ca
import numpy as np

from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.world.geometry import Obstacle, check_obstacles, obstacle_arrays
from density_planner_ros.core.model.systems import TrackingSystem, wrap_angle

#: ipopt return statuses that count as converged.
_CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: ipopt return statuses that mean "no feasible point near here".
_INFEASIBLE = ("Infeasible_Problem_Detected",)
#: Human reasons for the ipopt statuses a caller is likely to meet.
_REASONS = {
    "Infeasible_Problem_Detected": "ipopt converged to a point of local infeasibility "
                                   "(goal region unreachable under the control bounds)",
    "Maximum_Iterations_Exceeded": "iteration limit reached before convergence",
    "Maximum_CpuTime_Exceeded": "CPU time limit reached before convergence",
    "Restoration_Failed": "ipopt's feasibility restoration failed",
    "Error_In_Step_Computation": "ipopt could not compute a search direction",
    "Invalid_Number_Detected": "NaN or Inf in the problem functions",
}
#: The goal constraint uses a radius this much smaller than ``goal_tolerance`` so that
#: the exact rollout of the clipped controls still lands inside the region when the
#: constraint is active (the effort term pushes the end point onto its boundary).
_GOAL_MARGIN = 1e-3
#: Controls may leave their bounds by ipopt's bound relaxation (about 1e-8); more
#: than this means the iterate is not a valid plan.
_BOUND_TOL = 1e-6
#: Built problem shapes kept in memory (the replanner needs at most ``segments`` of them).
_CACHE_SIZE = 16


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, bool) and math.isfinite(float(value)))


@dataclass(frozen=True)
class PlannerSettings:
    """Shape, goal region, objective weights and solver budget of the NLP."""

    segments: int = 10            #: N, one constant control per segment
    steps_per_segment: int = 50   #: L Euler steps per segment (dt from SystemConfig)
    goal_tolerance: float = 0.3   #: m, radius of the goal region around the goal position
    effort_weight: float = 1e-3   #: weight of sum ||u_j||^2 (picks one plan among many)
    max_iter: int = 300           #: ipopt iteration limit
    max_cpu_time: float = 10.0    #: s, ipopt CPU time limit
    #: A plan whose sum of squared slacks exceeds this is not collision-free with
    #: respect to the NLP's own (possibly inflated) obstacles. Reported, not an error.
    slack_tolerance: float = 1e-6

    def __post_init__(self) -> None:
        _check(_is_int(self.segments) and self.segments >= 1,
               f"segments must be an integer >= 1, got {self.segments!r}")
        _check(_is_int(self.steps_per_segment) and self.steps_per_segment >= 1,
               f"steps_per_segment must be an integer >= 1, got {self.steps_per_segment!r}")
        _check(_is_real(self.goal_tolerance) and self.goal_tolerance > 0,
               f"goal_tolerance must be a finite number > 0, got {self.goal_tolerance!r}")
        _check(_is_real(self.effort_weight) and self.effort_weight >= 0,
               f"effort_weight must be a finite number >= 0, got {self.effort_weight!r}")
        _check(_is_int(self.max_iter) and self.max_iter >= 1,
               f"max_iter must be an integer >= 1, got {self.max_iter!r}")
        _check(_is_real(self.max_cpu_time) and self.max_cpu_time > 0,
               f"max_cpu_time must be a finite number > 0, got {self.max_cpu_time!r}")
        _check(_is_real(self.slack_tolerance) and self.slack_tolerance >= 0,
               f"slack_tolerance must be a finite number >= 0, got {self.slack_tolerance!r}")


@dataclass
class PlanResult:
    """Outcome of one NLP solve; always carries an executable plan (maybe a bad one)."""

    #: Solver converged (or acceptable) AND the goal region is reached AND the controls
    #: respect their bounds. Says nothing about collisions: see ``collision_free``.
    success: bool
    status: str            #: "solved" | "infeasible" | "failed"
    message: str           #: ipopt return status and a human reason
    states: np.ndarray     #: (N*L+1, state_dim) exact Euler rollout of ``controls``
    controls: np.ndarray   #: (N, control_dim), inside the control bounds
    #: Sum of squared slacks the returned states need, sum max(0, r_i^2 - ||p_k - c_i||^2),
    #: with the NLP's (inflated) radii. Equals the NLP's slack term at its optimum.
    slack_sq_sum: float
    solve_time_s: float    #: wall time of the whole plan() call, graph build included
    iterations: int        #: ipopt iterations (0 when rejected before solving)
    #: ``slack_sq_sum <= settings.slack_tolerance``: no state enters an (inflated) obstacle.
    collision_free: bool = False


@dataclass
class _Problem:
    """One built Opti problem with its variables and parameters, reused across plans."""

    opti: ca.Opti
    states: ca.MX     # (n, T+1)
    controls: ca.MX   # (m, N)
    slacks: ca.MX | None   # (M, T+1), None without obstacles
    start: ca.MX      # (n,)
    goal: ca.MX       # (p,)
    centers: ca.MX | None  # (M, p)
    radii: ca.MX | None    # (M,)


class ReferencePlanner:
    """Plans reference trajectories with the Appendix C NLP, caching the built problems.

    Building the CasADi graph and the expanded ipopt solver costs about as much as a
    whole solve (~0.3 s for the car with 10 x 50 steps), and the replanner calls
    :meth:`plan` repeatedly with the same shape, so one problem is built per
    (segments, number of obstacles) and only its parameters (start, goal, obstacle
    centres and radii) change between calls. A lock serialises solves because an
    ``Opti`` instance is not re-entrant (ROS callbacks may run on several threads).
    """

    def __init__(self, config: SystemConfig, settings: PlannerSettings = PlannerSettings()):
        if not isinstance(settings, PlannerSettings):
            raise ConfigError(f"settings must be a PlannerSettings, got {type(settings).__name__}")
        _check(settings.steps_per_segment <= config.horizon,
               f"steps_per_segment ({settings.steps_per_segment}) exceeds the {config.system} "
               f"horizon ({config.horizon}) the risk estimator can verify per segment")
        self.config = config
        self.settings = settings
        self.system = TrackingSystem(config)
        self._low = np.asarray(config.control_low, dtype=float)
        self._high = np.asarray(config.control_high, dtype=float)
        self._problems: OrderedDict[tuple[int, int], _Problem] = OrderedDict()
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ public
    def plan(self, start: Sequence[float] | np.ndarray, goal: Sequence[float] | np.ndarray,
             obstacles: Sequence[Obstacle], *, segments: int | None = None,
             inflate: float = 0.0,
             warm_start: PlanResult | np.ndarray | None = None) -> PlanResult:
        """Plan from the full state ``start`` into the goal region around ``goal``.

        ``goal`` is a position or a full state (only its position is constrained).
        ``inflate`` adds a safety distance to every obstacle radius (the ``d=...``
        baselines). ``segments`` overrides ``settings.segments`` (the replanner plans
        the remainder of a trajectory). ``warm_start`` is a previous result or an
        (N', m) control array: its last ``segments`` controls seed the solver (or, if
        it is shorter, its controls stretched over the horizon). Never raises for a
        solve that fails; raises :class:`ConfigError` for malformed inputs.
        """
        t0 = time.perf_counter()
        cfg, sys_ = self.config, self.system
        n, p = cfg.state_dim, cfg.position_dim
        q0 = self._finite_vector("start", start)
        _check(q0.size == n, f"start must be a full {cfg.system} state of {n} numbers, "
                             f"got {q0.size}")
        g = self._finite_vector("goal", goal)
        _check(g.size in (p, n), f"goal must have {p} (position) or {n} (state) numbers, "
                                 f"got {g.size}")
        goal_pos = g[:p]
        nseg = self.settings.segments if segments is None else segments
        _check(_is_int(nseg) and nseg >= 1, f"segments must be an integer >= 1, got {nseg!r}")
        nseg = int(nseg)
        _check(_is_real(inflate) and inflate >= 0,
               f"inflate must be a finite number >= 0, got {inflate!r}")
        obstacles = tuple(obstacles)
        _check(all(isinstance(o, Obstacle) for o in obstacles),
               "obstacles must be geometry.Obstacle instances")
        obs = tuple(o.inflated(float(inflate)) for o in check_obstacles(obstacles, p))
        steps = nseg * self.settings.steps_per_segment
        if warm_start is None:
            u_guess, _ = self._pursuit_controls(q0, goal_pos, nseg)
        else:
            u_guess = np.clip(self._warm_controls(warm_start, nseg), self._low, self._high)

        reach = self._reach_shortfall(q0, goal_pos, steps)
        if reach > 0:
            states = sys_.reference_rollout(q0, u_guess, self.settings.steps_per_segment)
            slack = self._slack(states, obs)
            return PlanResult(
                success=False, status="infeasible",
                message=f"goal unreachable: it lies {reach:.3g} m beyond the region the "
                        f"speed limits allow in {steps} steps ({steps * cfg.dt:.3g} s)",
                states=states, controls=u_guess, slack_sq_sum=slack,
                solve_time_s=time.perf_counter() - t0, iterations=0,
                collision_free=slack <= self.settings.slack_tolerance)

        with self._lock:
            prob = self._problem(nseg, len(obs))
            result = self._result(q0, goal_pos, obs, *self._solve(prob, q0, goal_pos, obs,
                                                                 u_guess), t0)
            if warm_start is not None or (result.success and result.collision_free):
                return result
            for side, guess in self._detour_guesses(q0, goal_pos, obs, nseg):
                alt = self._result(q0, goal_pos, obs, *self._solve(prob, q0, goal_pos, obs,
                                                                  guess), t0)
                if alt.success and alt.collision_free:
                    return replace(alt, message=f"{alt.message} (from a guess passing the "
                                                f"first obstacle on its {side}: the straight "
                                                f"guess gave {result.message})")
        return result

    # ------------------------------------------------------------------ inputs
    @staticmethod
    def _finite_vector(name: str, value: Any) -> np.ndarray:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{name} must be a list of numbers, got {value!r}") from exc
        _check(arr.ndim == 1, f"{name} must be a flat list of numbers, got shape {arr.shape}")
        _check(bool(np.all(np.isfinite(arr))), f"{name} must be finite, got {arr.tolist()}")
        return arr

    def _warm_controls(self, warm: PlanResult | np.ndarray, nseg: int) -> np.ndarray:
        """Controls of a previous plan mapped onto ``nseg`` segments.

        With at least ``nseg`` segments the last ``nseg`` are used: that is the
        remainder of the old plan, which is what the replanner re-plans from a later
        segment boundary. With fewer, the old controls are stretched over the longer
        horizon with their rates scaled down by the same factor, so the initial guess
        traces the same path in the new time.
        """
        u = np.asarray(warm.controls if isinstance(warm, PlanResult) else warm, dtype=float)
        m = self.config.control_dim
        _check(u.ndim == 2 and u.shape[1] == m and u.shape[0] >= 1,
               f"warm_start controls must have shape (segments, {m}), got {u.shape}")
        _check(bool(np.all(np.isfinite(u))), "warm_start controls must be finite")
        old = u.shape[0]
        if old >= nseg:
            return u[old - nseg:].copy()
        idx = (np.arange(nseg) * old) // nseg
        return u[idx] * (old / nseg)

    def _pursuit_controls(self, q0: np.ndarray, goal_pos: np.ndarray, nseg: int
                          ) -> tuple[np.ndarray, np.ndarray]:
        """A cold-start guess: per segment, turn towards the goal and go at the speed
        that reaches it in the remaining time (pure pursuit rolled out with Euler).
        Returns the controls and the state the rollout ends in.

        It ignores obstacles; the slacks start at the values this guess needs, so the
        first iterate is feasible for the collision constraints.
        """
        L, dt = self.settings.steps_per_segment, self.config.dt
        sys_, lo, hi = self.system, self._low, self._high
        p = self.config.position_dim
        q = q0.copy()
        u = np.zeros((nseg, self.config.control_dim))
        for j in range(nseg):
            remaining = (nseg - j) * L * dt
            delta = goal_pos - q[:p]
            heading = wrap_angle(np.arctan2(delta[1], delta[0]) - q[-1])
            u[j, 0] = np.hypot(delta[0], delta[1]) / remaining
            if sys_.has_z:
                u[j, 1] = delta[2] / remaining
            u[j, -1] = heading / (L * dt)
            u[j] = np.clip(u[j], lo, hi)
            q = sys_.reference_rollout(q, u[j], L)[-1]
        return u, q

    #: a detour guess passes the blocking obstacle this far beyond its surface, at least
    #: (or half its radius, if more)
    DETOUR_CLEARANCE = 0.2

    def _detour_guesses(self, q0: np.ndarray, goal_pos: np.ndarray,
                        obs: tuple[Obstacle, ...], nseg: int):
        """Cold-start guesses (side, controls) that pass the first obstacle on the straight
        line to the goal on one side: pursuit of a waypoint beside it, then of the goal.

        The pursuit guess ignores obstacles; with a disc right on the line ipopt starts
        symmetric, on the ridge between going left and going right, and from some starts
        does not leave it within its iteration limit (0.1-0.4 m before a disc on the line).
        Per side, the waypoint's place (abeam of the obstacle's centre or up to 1.5 radii
        before it) and the segments taken to it are the ones whose rollout enters the
        obstacles least (a few rollouts, no solve); the better side comes first. Tried
        only when the pursuit guess failed."""
        if nseg < 2 or not obs:
            return
        a, b = q0[:2], goal_pos[:2]
        length = float(np.hypot(*(b - a)))
        if length <= 0:
            return
        along = (b - a) / length
        hit = []
        for o in obs:
            c = np.asarray(o.center, float)[:2]
            t = float(np.clip((c - a) @ along, 0.0, length))
            if np.hypot(*(a + t * along - c)) < o.radius:
                hit.append((t, c, o.radius))
        if not hit:
            return
        t, c, r = min(hit, key=lambda h: h[0])
        normal = np.array([-along[1], along[0]])
        p, L = self.config.position_dim, self.settings.steps_per_segment
        best = []
        for side, sign in (("left", 1.0), ("right", -1.0)):
            tried = []
            for back in (0.0, 0.5, 1.0, 1.5):
                way = goal_pos.astype(float).copy()
                way[:2] = c + sign * (r + max(self.DETOUR_CLEARANCE, 0.5 * r)) * normal \
                    - back * r * along
                if p > 2:                   # height: on the straight line at that fraction
                    way[2:] = q0[2:p] + (goal_pos[2:] - q0[2:p]) * (t / length)
                for k in range(1, nseg):
                    first, q_way = self._pursuit_controls(q0, way, k)
                    u = np.vstack([first, self._pursuit_controls(q_way, goal_pos, nseg - k)[0]])
                    slack = self._slack(self.system.reference_rollout(q0, u, L), obs)
                    tried.append((slack, k, back, u))
            slack, *_, u = min(tried, key=lambda x: x[:3])
            best.append((slack, side, u))
        for _, side, u in sorted(best, key=lambda x: x[0]):
            yield side, u

    def _reach_shortfall(self, q0: np.ndarray, goal_pos: np.ndarray, steps: int) -> float:
        """Distance (m) by which the goal region misses a superset of the reachable set.

        In ``steps`` Euler steps the planar position moves at most ``v_max T dt`` and
        the height at most ``vz_max T dt`` (the turn-rate limit only shrinks this), so a
        positive result proves the NLP infeasible without solving it.
        """
        dt, lo, hi = self.config.dt, self._low, self._high
        horizon = steps * dt
        vmax = max(abs(lo[0]), abs(hi[0]))
        dxy = math.hypot(*(goal_pos[:2] - q0[:2]))
        excess = [max(dxy - vmax * horizon, 0.0)]
        if self.system.has_z:
            vzmax = max(abs(lo[1]), abs(hi[1]))
            excess.append(max(abs(goal_pos[2] - q0[2]) - vzmax * horizon, 0.0))
        return math.hypot(*excess) - self.settings.goal_tolerance

    # ------------------------------------------------------------------ NLP
    def _problem(self, nseg: int, n_obs: int) -> _Problem:
        """The cached problem of this shape, built on first use (LRU-bounded)."""
        key = (nseg, n_obs)
        if key in self._problems:
            self._problems.move_to_end(key)
            return self._problems[key]
        prob = self._build(nseg, n_obs)
        self._problems[key] = prob
        if len(self._problems) > _CACHE_SIZE:
            self._problems.popitem(last=False)
        return prob

    def _build(self, nseg: int, n_obs: int) -> _Problem:
        cfg, st = self.config, self.settings
        n, m, p = cfg.state_dim, cfg.control_dim, cfg.position_dim
        L, T = st.steps_per_segment, nseg * st.steps_per_segment
        opti = ca.Opti()
        X = opti.variable(n, T + 1)
        U = opti.variable(m, nseg)
        start = opti.parameter(n)
        goal = opti.parameter(p)

        # Vectorised multiple shooting: one matrix equality for all T Euler steps.
        Uk = ca.reshape(ca.repmat(U, L, 1), m, T)   # column k holds u_{k // L}
        Xk = X[:, :T]
        rows = self.system.vector_field(Xk[n - 1, :], [Uk[i, :] for i in range(m)],
                                        cos=ca.cos, sin=ca.sin)
        opti.subject_to(X[:, 1:] == Xk + cfg.dt * ca.vertcat(*rows))
        opti.subject_to(X[:, 0] == start)
        goal_radius = st.goal_tolerance * (1.0 - _GOAL_MARGIN)
        opti.subject_to(ca.sumsqr(X[:p, T] - goal) <= goal_radius ** 2)
        opti.subject_to(opti.bounded(ca.repmat(ca.DM(self._low), 1, nseg), U,
                                     ca.repmat(ca.DM(self._high), 1, nseg)))

        objective = st.effort_weight * ca.sumsqr(U)
        G = centers = radii = None
        if n_obs:
            G = opti.variable(n_obs, T + 1)
            centers = opti.parameter(n_obs, p)
            radii = opti.parameter(n_obs)
            for i in range(n_obs):
                d2 = ca.sum1((X[:p, :] - ca.repmat(centers[i, :].T, 1, T + 1)) ** 2)
                opti.subject_to(d2 + G[i, :] ** 2 >= radii[i] ** 2)
            objective = objective + ca.sumsqr(G)
        opti.minimize(objective)
        # expand: evaluate the graph as SX, cheaper than MX for this scalar-heavy graph.
        # Adaptive barrier updates beat ipopt's monotone default on 10 random
        # 3-obstacle car scenes (median 34 instead of 45 iterations, worst 65 instead
        # of 215) and made a warm start from a previous optimum the faster start.
        opti.solver("ipopt", {"print_time": False, "expand": True},
                    {"print_level": 0, "sb": "yes", "max_iter": st.max_iter,
                     "max_cpu_time": st.max_cpu_time, "mu_strategy": "adaptive"})
        return _Problem(opti, X, U, G, start, goal, centers, radii)

    def _solve(self, prob: _Problem, q0: np.ndarray, goal_pos: np.ndarray,
               obs: tuple[Obstacle, ...], u_guess: np.ndarray) -> tuple[str, int, np.ndarray]:
        """Set parameters and initial guess, run ipopt, return (status, iters, controls)."""
        opti = prob.opti
        states = self.system.reference_rollout(q0, u_guess, self.settings.steps_per_segment)
        opti.set_value(prob.start, q0)
        opti.set_value(prob.goal, goal_pos)
        opti.set_initial(prob.states, states.T)
        opti.set_initial(prob.controls, u_guess.T)
        if obs:
            centers, radii = obstacle_arrays(obs)
            opti.set_value(prob.centers, centers)
            opti.set_value(prob.radii, radii)
            d2 = ((states[None, :, :centers.shape[1]] - centers[:, None, :]) ** 2).sum(-1)
            opti.set_initial(prob.slacks, np.sqrt(np.maximum(radii[:, None] ** 2 - d2, 0.0)))
        try:
            sol = opti.solve()
            u = np.asarray(sol.value(prob.controls), dtype=float)
            stats = sol.stats()
        except RuntimeError:
            # Opti raises when ipopt does not converge; its last iterate is the best
            # plan available and is still judged (and returned) like a converged one.
            u = np.asarray(opti.debug.value(prob.controls), dtype=float)
            stats = opti.debug.stats()
        u = u.reshape(self.config.control_dim, -1).T
        return str(stats.get("return_status", "unknown")), int(stats.get("iter_count", 0)), u

    # ------------------------------------------------------------------ result
    def _slack(self, states: np.ndarray, obs: tuple[Obstacle, ...]) -> float:
        if not obs:
            return 0.0
        centers, radii = obstacle_arrays(obs)
        p = centers.shape[1]
        d2 = ((states[:, None, :p] - centers[None]) ** 2).sum(-1)
        return float(np.maximum(radii[None] ** 2 - d2, 0.0).sum())

    def _result(self, q0: np.ndarray, goal_pos: np.ndarray, obs: tuple[Obstacle, ...],
                ret_status: str, iterations: int, u_raw: np.ndarray, t0: float) -> PlanResult:
        """Judge the solver's iterate on the exact rollout of its clipped controls."""
        st, p = self.settings, self.config.position_dim
        bound_violation = float(max(np.max(self._low - u_raw), np.max(u_raw - self._high), 0.0))
        controls = np.clip(u_raw, self._low, self._high)
        states = self.system.reference_rollout(q0, controls, st.steps_per_segment)
        slack = self._slack(states, obs)
        miss = float(np.linalg.norm(states[-1, :p] - goal_pos))
        collision_free = slack <= st.slack_tolerance

        problems = []
        if ret_status not in _CONVERGED:
            problems.append(_REASONS.get(ret_status, "solver did not converge"))
        if miss > st.goal_tolerance:
            problems.append(f"final position {miss:.3g} m from the goal "
                            f"(tolerance {st.goal_tolerance:.3g} m)")
        if bound_violation > _BOUND_TOL:
            problems.append(f"controls left their bounds by {bound_violation:.3g} (clipped)")
        success = not problems
        if success:
            status = "solved"
        elif ret_status in _INFEASIBLE:
            status = "infeasible"
        else:
            status = "failed"
        message = f"ipopt: {ret_status}"
        if problems:
            message += "; " + "; ".join(problems)
        if not collision_free:
            message += (f"; not collision-free: slack sum {slack:.3g} > "
                        f"{st.slack_tolerance:.3g}")
        return PlanResult(success=success, status=status, message=message, states=states,
                          controls=controls, slack_sq_sum=slack,
                          solve_time_s=time.perf_counter() - t0, iterations=iterations,
                          collision_free=collision_free)
