"""A robot's closed loop: its kinematics and tracking controller (its robot file).

Unicycle (the paper's car, Appendix A): state (x, y, theta), controls (v, w).
Hovercraft (Appendix B): state (x, y, z, theta), controls (v, v_z, w).
Controllers: the paper's Lyapunov controller (``kanayama``, :class:`TrackingSystem`) and a
regulated pure pursuit with a first-order actuator lag (``pure_pursuit``,
:class:`PurePursuitSystem`, whose lag state extends the error) and a controller identified
from recorded runs (``identified``: :class:`IdentifiedSystem`, or
:class:`IdentifiedLagSystem` when the fit also identified an actuator lag from the
odometry's twist).

The tracking error follows Kanayama's convention (docs/design.md):
``e_xy = R(theta) (p_ref - p)``, ``e_z = z_ref - z``, ``e_theta = theta_ref - theta``
with ``R(theta) = [[cos, sin], [-sin, cos]]``. The appendix writes ``p - p_ref``; with
that sign its own controller diverges. Constant additive disturbances ``d`` enter the
controls. The tracking controller is not saturated: the control limits of the config
bound the *reference* controls the planner may choose, which keeps the closed loop
smooth and the Liouville divergence exact.

Everything is vectorised over a leading sample axis. Simulation is forward Euler in
the world frame, the ground truth of the whole project. Because an Euler step
commutes with rigid motions of the plane, the error after k steps depends only on
(e0, d, u_ref), which is what makes a single learned flow map valid for any
reference pose.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.model.identified import ControllerWeights, robot_controller

Array = np.ndarray


def wrap_angle(a: Array) -> Array:
    """Wrap angles to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def same_state(a: Array, b: Array, atol: float = 1e-6) -> bool:
    """Whether two states (heading last) are the same one: every coordinate within ``atol``,
    the heading compared modulo 2 pi. How a plan is matched to the estimate it starts at."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d[..., -1] = wrap_angle(d[..., -1])
    return bool(np.max(np.abs(d)) <= atol)


class TrackingSystem:
    """Dynamics, tracking controller and closed-loop error flow of one robot model: the
    robot's interface. ``TrackingSystem(config)`` builds the class of the robot's
    controller (:class:`PurePursuitSystem` for ``pure_pursuit``, :class:`IdentifiedSystem`
    for ``identified``).

    Layouts (last axis): state q = (x, y[, z], theta); error e = (e_x, e_y[, e_z], e_theta)
    followed by the controller's own state (none for Kanayama); control u = (v[, v_z], w);
    disturbance d in the order of u.
    """

    def __new__(cls, config: SystemConfig, *args: Any):
        if cls is TrackingSystem and config.controller == "pure_pursuit":
            cls = PurePursuitSystem
        if cls is TrackingSystem and config.controller == "identified":
            cls = IdentifiedLagSystem if config.error_dim > config.state_dim else IdentifiedSystem
        return super().__new__(cls)

    def __init__(self, config: SystemConfig):
        self.config = config
        self.name = config.system
        self.has_z = config.kinematics == "hovercraft"
        self.dt = float(config.dt)
        self.n = config.state_dim
        self.m = config.control_dim
        self._set_gains(config.gains)

    def _set_gains(self, g: Any) -> None:
        self.k1, self.k2, self.k3 = float(g["k1"]), float(g["k2"]), float(g["k3"])
        self.k4 = float(g["k4"]) if self.has_z else 0.0

    # ------------------------------------------------------------------ world frame
    def vector_field(self, theta: Any, u: Sequence[Any], cos: Callable[[Any], Any] = np.cos,
                     sin: Callable[[Any], Any] = np.sin) -> list[Any]:
        """The components of q' = f(q, u) -- x', y'[, z'], theta' -- from the heading and the
        control components ``u`` (speed[, climb rate], turn rate).

        The one definition of the dynamics: numpy arrays here (:meth:`dynamics`), CasADi
        expressions in the NLP (``cos=ca.cos``, ``sin=ca.sin``), so the planner's model and
        the simulated robot cannot drift apart."""
        rows = [u[0] * cos(theta), u[0] * sin(theta)]
        if self.has_z:
            rows.append(u[1])
        rows.append(u[-1])
        return rows

    def dynamics(self, q: Array, u: Array) -> Array:
        """World-frame vector field q' = f(q, u)."""
        rows = self.vector_field(q[..., -1], [u[..., i] for i in range(self.m)])
        out = np.empty(np.broadcast_shapes(q.shape, u.shape[:-1] + (self.n,)))
        for i, r in enumerate(rows):
            out[..., i] = r
        return out

    def error(self, q: Array, q_ref: Array) -> Array:
        """Kanayama tracking error of state q with respect to reference q_ref."""
        th = q[..., -1]
        rows = self.error_rows([q[..., i] for i in range(self.n)],
                               [q_ref[..., i] for i in range(self.n)], np.cos(th), np.sin(th))
        e = np.empty(np.broadcast_shapes(q.shape, q_ref.shape))
        for i, r in enumerate(rows):
            e[..., i] = r
        return e

    def error_rows(self, q: Sequence[Any], q_ref: Sequence[Any], c: Any, s: Any) -> list[Any]:
        """The components of :meth:`error` from those of q and q_ref and the cosine and sine
        of q's heading (computed once where the dynamics need them too)."""
        dx = q_ref[0] - q[0]
        dy = q_ref[1] - q[1]
        rows = [c * dx + s * dy, -s * dx + c * dy]
        if self.has_z:
            rows.append(q_ref[2] - q[2])
        rows.append(wrap_angle(q_ref[-1] - q[-1]))
        return rows

    def state_from_error(self, e: Array, q_ref: Array) -> Array:
        """Inverse of :meth:`error`: p = p_ref - R(theta)^T e_xy, theta = theta_ref - e_theta
        (from the kinematic part of the error)."""
        e = e[..., :self.n]
        th = q_ref[..., -1] - e[..., -1]
        q = np.empty(np.broadcast_shapes(e.shape, q_ref.shape), dtype=np.result_type(e, q_ref))
        self._fill_position(q, e, q_ref, th)
        q[..., -1] = th
        return q

    def position_from_error(self, e: Array, q_ref: Array) -> Array:
        """World position (x, y[, z]) of the robot whose error to q_ref is e: the position
        part of :meth:`state_from_error`, bitwise, in a contiguous array of its own (the
        estimators compute it for every pushed sample and step)."""
        e = e[..., :self.n]
        th = q_ref[..., -1] - e[..., -1]
        shape = np.broadcast_shapes(e.shape, q_ref.shape)
        p = np.empty(shape[:-1] + (self.n - 1,), dtype=np.result_type(e, q_ref))
        self._fill_position(p, e, q_ref, th)
        return p

    def _fill_position(self, out: Array, e: Array, q_ref: Array, th: Array) -> None:
        """Write p = p_ref - R(theta)^T e_xy[, z_ref - e_z] into out[..., :n - 1]."""
        c, s = np.cos(th), np.sin(th)
        out[..., 0] = q_ref[..., 0] - (c * e[..., 0] - s * e[..., 1])
        out[..., 1] = q_ref[..., 1] - (s * e[..., 0] + c * e[..., 1])
        if self.has_z:
            out[..., 2] = q_ref[..., 2] - e[..., 2]

    def controller_from_error(self, e: Array, u_ref: Array, d: Array) -> Array:
        """Lyapunov tracking control (with its additive disturbance) given the error."""
        u = np.empty(np.broadcast_shapes(e.shape[:-1] + (self.m,), u_ref.shape, d.shape))
        rows = self.control_rows([e[..., i] for i in range(self.n)],
                                 [u_ref[..., i] for i in range(self.m)],
                                 [d[..., i] for i in range(self.m)])
        for i, r in enumerate(rows):
            u[..., i] = r
        return u

    def control_rows(self, e: Sequence[Any], u_ref: Sequence[Any], d: Sequence[Any]
                     ) -> list[Any]:
        """The components of :meth:`controller_from_error` from those of e, u_ref and d."""
        v_r, cos_e, sin_e = u_ref[0], np.cos(e[-1]), np.sin(e[-1])
        rows = [v_r * cos_e + self.k1 * e[0] + d[0]]
        if self.has_z:
            rows.append(u_ref[1] + self.k4 * e[2] + d[1])
        rows.append(u_ref[-1] + v_r * (self.k2 * e[1] + self.k3 * sin_e) + d[-1])
        return rows

    def controller(self, q: Array, q_ref: Array, u_ref: Array, d: Array) -> Array:
        """Tracking control of state q towards q_ref (appendix controller, docs/design.md sign)."""
        return self.controller_from_error(self.error(q, q_ref), u_ref, d)

    def euler_step(self, q: Array, u: Array) -> Array:
        return q + self.dt * self.dynamics(q, u)

    def controller_state(self, e0: Array, u_ref: Array) -> Array | None:
        """The controller's own state at a rollout's start from its error (None: the
        controller has none)."""
        return None

    def closed_loop_step(self, q: Array, c: Array | None, q_ref: Array, u_ref: Array,
                         d: Array) -> tuple[Array, Array | None, Array]:
        """One world-frame Euler step of the closed loop: the state q and the controller's
        state c (:meth:`controller_state`) after it, towards q_ref under u_ref and
        disturbance d, and the controls the robot moved with."""
        u = self.controller(q, q_ref, u_ref, d)
        return self.euler_step(q, u), c, u

    def next_segment_errors(self, e: Array, u_prev: Array, u_next: Array) -> Array:
        """The errors at a segment's end as the next segment's initial errors (its reference
        control is ``u_next``): the same for a controller without state of its own."""
        return e

    def reference_rollout(self, start: Array, controls: Array, steps_per_segment: int) -> Array:
        """Reference states for piecewise-constant controls: shape (N*L+1, n).

        The forward-Euler recursion of :meth:`euler_step`, in closed form per segment: with
        a constant control the heading is an arithmetic sequence, so each position is the
        start plus a cumulative sum (the same sums as the step-by-step loop, to rounding).
        """
        controls = np.atleast_2d(np.asarray(controls, dtype=float))
        q = np.asarray(start, dtype=float).copy()
        L, dt = int(steps_per_segment), self.dt
        out = np.empty((controls.shape[0] * L + 1, self.n))
        out[0] = q
        k = np.arange(L)
        for j, u in enumerate(controls):
            th = q[-1] + dt * u[-1] * k                       # heading at steps 0..L-1
            seg = out[1 + j * L:1 + (j + 1) * L]
            seg[:, 0] = q[0] + dt * u[0] * np.cumsum(np.cos(th))
            seg[:, 1] = q[1] + dt * u[0] * np.cumsum(np.sin(th))
            if self.has_z:
                seg[:, 2] = q[2] + dt * u[1] * (k + 1)
            seg[:, -1] = q[-1] + dt * u[-1] * (k + 1)
            q = seg[-1].copy()
        return out

    def simulate_world(self, q0: Array, q_ref0: Array, u_ref: Array, d: Array,
                       steps: int) -> tuple[Array, Array]:
        """Closed-loop world-frame Euler rollouts for one constant reference control.

        q0: (n_samples, n); q_ref0: (n,); u_ref: (m,) or (n_samples, m); d: (n_samples, m).
        Returns (states (steps+1, n_samples, n), reference states (steps+1, n)).
        """
        q = np.array(q0, dtype=float)
        q_ref = np.array(q_ref0, dtype=float)
        qs, refs = [q], [q_ref]
        for _ in range(steps):
            u = self.controller(q, q_ref, u_ref, d)
            q = self.euler_step(q, u)
            q_ref = self.euler_step(q_ref, u_ref)
            qs.append(q)
            refs.append(q_ref)
        return np.asarray(qs), np.asarray(refs)

    # ------------------------------------------------------------------ error frame
    def error_dynamics(self, e: Array, d: Array, u_ref: Array) -> Array:
        """Closed-form closed-loop error dynamics e' = F(e; d, u_ref) (constant u_ref)."""
        v_r = u_ref[..., 0]
        w = self.controller_from_error(e, u_ref, d)[..., -1]
        out = np.empty(np.broadcast_shapes(e.shape, d.shape[:-1] + (e.shape[-1],)))
        out[..., 0] = w * e[..., 1] - self.k1 * e[..., 0] - d[..., 0]
        out[..., 1] = -w * e[..., 0] + v_r * np.sin(e[..., -1])
        if self.has_z:
            out[..., 2] = -self.k4 * e[..., 2] - d[..., 1]
        out[..., -1] = -v_r * (self.k2 * e[..., 1] + self.k3 * np.sin(e[..., -1])) - d[..., -1]
        return out

    def divergence(self, e: Array, d: Array, u_ref: Array) -> Array:
        """div_e F in closed form: -k1 - v_r k2 e_x - v_r k3 cos(e_theta) [- k4]."""
        v_r = u_ref[..., 0]
        return (-self.k1 - v_r * self.k2 * e[..., 0] - v_r * self.k3 * np.cos(e[..., -1])
                - self.k4)

    def error_flow(self, e0: Array, d: Array, u_ref: Array, steps: int,
                   density: bool = True) -> tuple[Array, Array]:
        """Exact (Euler) error flow and Liouville log-density ratio for constant u_ref.

        The states come from world-frame rollouts against a reference that starts at the
        origin (the true discrete system); the density follows the augmented ODE (Eq. 6),
        d/dt log rho = -div_e F, integrated with the same Euler step (left at 0 without
        ``density``: a caller that needs the states only skips the divergence).
        Returns (e (steps+1, n_samples, n), log rho_t - log rho_0 (steps+1, n_samples)).
        """
        e0 = np.asarray(e0, dtype=float)
        rows = np.asarray(u_ref, dtype=float).reshape(-1, self.m)
        # one reference for all samples when they share its controls (the usual case):
        # the same arithmetic on scalars, broadcast
        ref_u = rows[0] if rows.shape[0] and np.all(rows == rows[:1]) else None
        u_ref = np.broadcast_to(np.asarray(u_ref, dtype=float), e0.shape[:-1] + (self.m,))
        d = np.asarray(d, dtype=float)
        # component by component, the heading's cosine and sine once per step (the
        # dynamics of a step use those of the error before it): the same arithmetic as
        # the array methods, bitwise, at a third of their cost per step for the few
        # hundred samples a check re-simulates
        q = list(np.moveaxis(self.state_from_error(e0, np.zeros(e0.shape[:-1] + (self.n,))),
                             -1, 0))
        c, s = np.cos(q[-1]), np.sin(q[-1])
        if ref_u is not None:         # the reference's steps: scalars, once per control
            refs = self._reference_steps(tuple(float(v) for v in ref_u), steps)
        else:
            q_ref = [np.zeros(e0.shape[:-1]) for _ in range(self.n)]
            refs = [(q_ref, np.cos(q_ref[-1]), np.sin(q_ref[-1]))]
            step_u = list(np.moveaxis(u_ref, -1, 0))
        u_rows = list(np.moveaxis(u_ref, -1, 0))
        d_rows = list(np.moveaxis(d, -1, 0))
        es = np.empty((steps + 1,) + e0.shape)
        logr = np.zeros((steps + 1,) + e0.shape[:-1])
        es[0] = e0
        e = list(np.moveaxis(e0, -1, 0))
        for k in range(steps):
            if density:
                logr[k + 1] = logr[k] - self.dt * self.divergence(es[k], d, u_ref)
            u = self.control_rows(e, u_rows, d_rows)
            q = [a + self.dt * f for a, f in
                 zip(q, self.vector_field(q[-1], u, cos=lambda _: c, sin=lambda _: s))]
            if ref_u is None:
                refs.append(self._reference_step(*refs[-1], step_u))
            q_ref = refs[k + 1][0]
            c, s = np.cos(q[-1]), np.sin(q[-1])
            e = self.error_rows(q, q_ref, c, s)
            for i, r in enumerate(e):
                es[k + 1, ..., i] = r
        return es, logr

    def _reference_step(self, q_ref: list[Any], c_ref: Any, s_ref: Any, step_u: list[Any]
                        ) -> tuple[list[Any], Any, Any]:
        """One Euler step of :meth:`error_flow`'s reference (its components, the cosine
        and sine of its heading) under the reference controls ``step_u``."""
        q_ref = [a + self.dt * f for a, f in
                 zip(q_ref, self.vector_field(q_ref[-1], step_u, cos=lambda _: c_ref,
                                              sin=lambda _: s_ref))]
        return q_ref, np.cos(q_ref[-1]), np.sin(q_ref[-1])

    def _reference_steps(self, ref_u: tuple[float, ...], steps: int
                         ) -> list[tuple[list[Any], Any, Any]]:
        """Steps 0..steps of the reference from the origin under one constant control (the
        same scalar arithmetic as step by step): kept per control, so the re-simulations of
        a plan's segments do not recompute them for every sample batch."""
        cache = self.__dict__.setdefault("_reference_cache", {})
        refs = cache.get(ref_u)
        if refs is not None and len(refs) > steps:
            return refs
        # extended in a list of its own, then stored whole: a list another thread reads
        # is never changed
        zero = [np.float64(0.0)] * self.n
        refs = list(refs or [(zero, np.cos(zero[-1]), np.sin(zero[-1]))])
        step_u = [np.float64(v) for v in ref_u]
        while len(refs) <= steps:
            refs.append(self._reference_step(*refs[-1], step_u))
        if len(cache) > 256:
            cache.clear()
        cache[ref_u] = refs
        return refs


class PurePursuitSystem(TrackingSystem):
    """A regulated pure pursuit (Nav2-like) on the timed reference, with a first-order
    actuator lag (docs/robots.md).

    The look-ahead point is the reference pose carried forward along its constant-control
    arc by ``l = clip(v_r lookahead_time, min_lookahead, max_lookahead)``; ``kappa = 2 P_y /
    |P|^2`` of that point P in the robot's frame; the commanded speed ``v_r cos e_theta +
    speed_gain e_x`` is slowed by ``1 / (|kappa| min_turn_radius)`` where the curvature is
    tighter than ``1 / min_turn_radius``; ``w = v kappa``. The actuators' actual controls a
    follow the command with ``a' = (u_c - a) / actuator_lag``; the robot moves with a + d.
    The error is the kinematic one followed by ``a - u_ref`` (e_v, e_w), so the error
    dynamics are autonomous in (e, d; u_ref); the kinematic error's rates depend on a, not
    on e, so the divergence is exactly ``-2 / actuator_lag``.
    """

    def _set_gains(self, g: Any) -> None:
        self.lookahead_time = float(g["lookahead_time"])
        self.min_lookahead, self.max_lookahead = float(g["min_lookahead"]), float(g["max_lookahead"])
        self.speed_gain = float(g["speed_gain"])
        self.min_turn_radius = float(g["min_turn_radius"])
        self.lag = float(g["actuator_lag"])

    def command(self, e: Array, u_ref: Array) -> Array:
        """The pure pursuit's commanded controls (v, w) for kinematic errors e."""
        v_r, w_r = u_ref[..., 0], u_ref[..., 1]
        look = np.clip(v_r * self.lookahead_time, self.min_lookahead, self.max_lookahead)
        kappa_r = np.divide(w_r, v_r, out=np.zeros(np.shape(v_r * w_r)), where=v_r > 0)
        half = 0.5 * kappa_r * look                       # half the arc's angle
        sx = look * np.sinc(2.0 * half / np.pi)           # the arc's chord in its frame
        sy = look * half * np.sinc(half / np.pi) ** 2     # l (1 - cos phi) / phi
        ce, se = np.cos(e[..., 2]), np.sin(e[..., 2])
        px = e[..., 0] + ce * sx - se * sy
        py = e[..., 1] + se * sx + ce * sy
        kappa = 2.0 * py / np.maximum(px * px + py * py, 1e-12)
        v = v_r * ce + self.speed_gain * e[..., 0]
        v = v * np.minimum(1.0, 1.0 / np.maximum(np.abs(kappa) * self.min_turn_radius, 1e-12))
        u = np.empty(np.broadcast_shapes(e.shape[:-1] + (2,), u_ref.shape))
        u[..., 0] = v
        u[..., 1] = v * kappa
        return u

    def controller_from_error(self, e: Array, u_ref: Array, d: Array) -> Array:
        """The controls the robot moves with: the actuators' a = u_ref + (e_v, e_w), plus d."""
        return self.moved_with(u_ref + e[..., self.n:], d)

    def moved_with(self, a: Array, d: Array) -> Array:
        """The controls the robot moves with from the actuators' a: here a + d (the
        disturbance acts after the lag)."""
        return a + d

    def lag_target(self, e: Array, u_ref: Array, d: Array) -> Array:
        """What the actuators follow: the command for kinematic errors e (d acts after the
        lag, not here)."""
        return self.command(e, u_ref)

    def controller(self, q: Array, q_ref: Array, u_ref: Array, d: Array) -> Array:
        raise TypeError("the pure pursuit's controls depend on its actuator state: use "
                        "closed_loop_step")

    def controller_state(self, e0: Array, u_ref: Array) -> Array:
        """The actuators' actual controls a = u_ref + (e_v, e_w)."""
        return np.asarray(u_ref, dtype=float) + np.asarray(e0, dtype=float)[..., self.n:]

    def closed_loop_step(self, q: Array, c: Array | None, q_ref: Array, u_ref: Array,
                         d: Array) -> tuple[Array, Array, Array]:
        u_c = self.lag_target(self.error(q, q_ref), u_ref, d)
        u = self.moved_with(c, d)
        return self.euler_step(q, u), c + self.dt * (u_c - c) / self.lag, u

    def next_segment_errors(self, e: Array, u_prev: Array, u_next: Array) -> Array:
        """The actuators keep their controls: (e_v, e_w) shift by u_prev - u_next."""
        out = np.array(e, copy=True)
        out[..., self.n:] += np.asarray(u_prev, dtype=out.dtype) - np.asarray(u_next, dtype=out.dtype)
        return out

    def error_dynamics(self, e: Array, d: Array, u_ref: Array) -> Array:
        """e' = F(e; d, u_ref): the kinematic error under the actual controls, the lag."""
        v_r, w_r = u_ref[..., 0], u_ref[..., 1]
        a = self.moved_with(u_ref + e[..., self.n:], d)
        out = np.empty(np.broadcast_shapes(e.shape, d.shape[:-1] + (e.shape[-1],)))
        out[..., 0] = a[..., 1] * e[..., 1] - a[..., 0] + v_r * np.cos(e[..., 2])
        out[..., 1] = -a[..., 1] * e[..., 0] + v_r * np.sin(e[..., 2])
        out[..., 2] = w_r - a[..., 1]
        out[..., self.n:] = (self.lag_target(e[..., :self.n], u_ref, d) - u_ref
                             - e[..., self.n:]) / self.lag
        return out

    def divergence(self, e: Array, d: Array, u_ref: Array) -> Array:
        """div_e F = -2 / actuator_lag (the kinematic rates depend on the lag state only)."""
        return np.full(np.broadcast_shapes(e.shape[:-1], d.shape[:-1]), -2.0 / self.lag)

    def error_flow(self, e0: Array, d: Array, u_ref: Array, steps: int,
                   density: bool = True) -> tuple[Array, Array]:
        """World-frame Euler rollouts of the closed loop (:meth:`closed_loop_step`) against a
        reference from the origin, their errors, and the Liouville log-density ratio."""
        e0 = np.asarray(e0, dtype=float)
        d = np.asarray(d, dtype=float)
        u_in = np.asarray(u_ref, dtype=float)
        u = np.broadcast_to(u_in, e0.shape[:-1] + (self.m,))
        # one reference control for every rollout: one reference state per step (the
        # same arithmetic as a row per rollout, a fraction of the work)
        one = _one_control(u_in)
        q_ref = np.zeros(self.n if one is not None else e0.shape[:-1] + (self.n,))
        q = self.state_from_error(e0, q_ref)
        c = self.controller_state(e0, u)
        es = np.empty((steps + 1,) + e0.shape)
        logr = np.zeros((steps + 1,) + e0.shape[:-1])
        es[0] = e0
        for k in range(steps):
            if density:
                logr[k + 1] = logr[k] - self.dt * self.divergence(es[k], d, u)
            q, c, _ = self.closed_loop_step(q, c, q_ref, u, d)
            q_ref = self.euler_step(q_ref, u if one is None else one)
            es[k + 1, ..., :self.n] = self.error(q, q_ref)
            es[k + 1, ..., self.n:] = c - u
        return es, logr


def identified_command(weights: ControllerWeights, e: Array, u_ref: Array,
                       bounds: np.ndarray | None = None) -> Array:
    """(v, omega) an identified controller commands at kinematic errors e (..., 3) and
    reference controls u_ref: the feedforward (v_ref cos e_theta, omega_ref) plus the
    learned correction (:mod:`density_planner_ros.core.model.identified`), no disturbance;
    saturated at ``bounds`` ((2, 2): low and high row, the robot file's
    ``identified.command_range``) where it has them."""
    e = np.asarray(e, dtype=float)
    u_in = np.asarray(u_ref, dtype=float)
    u_ref = np.broadcast_to(u_in, e.shape[:-1] + (2,))
    row = _one_control(u_in)
    if row is not None and e.ndim == 2:     # a segment's rollout: u_ref fixed, done once
        corr = weights.at_control(row).correction(e)
    else:
        corr = weights.correction(e, u_ref)[0]
    u = _corrected(e, u_ref, corr)
    return u if bounds is None else np.clip(u, bounds[0], bounds[1])


def _one_control(u_ref: np.ndarray) -> np.ndarray | None:
    """The single reference control every row of ``u_ref`` holds, where its layout says so
    (one row, or rows broadcast from one: stride 0), else None (rows may differ)."""
    if u_ref.ndim == 1:
        return u_ref
    if u_ref.ndim == 2 and (u_ref.shape[0] == 1 or u_ref.strides[0] == 0):
        return u_ref[0]
    return None


def _corrected(e: np.ndarray, u_ref: np.ndarray, corr: np.ndarray) -> np.ndarray:
    """The feedforward (v_ref cos e_theta, omega_ref) plus the correction ``corr``."""
    u = np.empty(e.shape[:-1] + (2,))
    u[..., 0] = u_ref[..., 0] * np.cos(e[..., -1]) + corr[..., 0]
    u[..., 1] = u_ref[..., 1] + corr[..., 1]
    return u


class _Identified:
    """What the identified loops share: a unicycle, the controller's weights and the range
    its commands saturate at.

    An MLP's output past the data it was fitted on grows without bound: from the corners of
    a training box, a controller identified on runs started within 0.6 m commanded hundreds
    of rad/s in one step and its closed loop diverged (errors of 1e16 in a second), which
    no network can learn. A robot's actuators saturate; the identified robot saturates
    where its data ended (``identified.command_range``, written by ``identify``: the
    commands it gave on its own fitting runs, widened by a quarter of their span each
    side). Inside that range the commands are unchanged, bitwise."""

    def __init__(self, config: SystemConfig, weights: ControllerWeights | None = None):
        """``weights``: the controller's (default: the checkpoint the robot file names)."""
        if config.kinematics != "unicycle":
            raise ConfigError(f"an identified controller drives a unicycle, not "
                              f"{config.kinematics} kinematics")
        super().__init__(config)  # type: ignore[call-arg]  # the TrackingSystem after it
        self.weights = weights if weights is not None else robot_controller(config)
        limits = config.identified.get("command_range") if config.identified else None
        self.command_bounds = None if limits is None else np.asarray(limits, dtype=float)


class IdentifiedSystem(_Identified, TrackingSystem):
    """The closed loop of a unicycle whose controller was identified from its recorded runs
    (:mod:`density_planner_ros.core.model.identified`: the MLP, why this structure), behind :class:`TrackingSystem`'s interface:
    world-frame Euler rollouts, the error flow with its exact Liouville divergence, the
    controller from the error. Everything a check, the data generator and the ground truth
    use goes through :meth:`control_rows` and :meth:`divergence`."""

    def _set_gains(self, g: Any) -> None:
        """The identified controller has no gains (a base robot's are not used)."""

    def _controls(self, e: Sequence[Any], u_ref: Sequence[Any], d: Sequence[Any]
                  ) -> tuple[np.ndarray, np.ndarray]:
        e_arr = np.stack(np.broadcast_arrays(*e), axis=-1)
        shape = e_arr.shape[:-1]
        u_arr = np.stack([np.broadcast_to(np.asarray(u, dtype=float), shape) for u in u_ref],
                         axis=-1)
        u = identified_command(self.weights, e_arr, u_arr, self.command_bounds)
        return u[..., 0] + d[0], u[..., 1] + d[-1]

    def control_rows(self, e: Sequence[Any], u_ref: Sequence[Any], d: Sequence[Any]
                     ) -> list[Any]:
        """(v, omega) of the identified controller with its additive disturbance."""
        return list(self._controls(e, u_ref, d))

    def error_dynamics(self, e: np.ndarray, d: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
        """The unicycle's error dynamics under the identified controller (module doc)."""
        e = np.asarray(e, dtype=float)
        shape = np.broadcast_shapes(e.shape[:-1], np.shape(d)[:-1], np.shape(u_ref)[:-1])
        e = np.broadcast_to(e, shape + (3,))
        u_ref = np.broadcast_to(np.asarray(u_ref, dtype=float), shape + (2,))
        d = np.broadcast_to(np.asarray(d, dtype=float), shape + (2,))
        v, w = self._controls(list(np.moveaxis(e, -1, 0)), list(np.moveaxis(u_ref, -1, 0)),
                              list(np.moveaxis(d, -1, 0)))
        out = np.empty(shape + (3,))
        out[..., 0] = w * e[..., 1] - v + u_ref[..., 0] * np.cos(e[..., 2])
        out[..., 1] = -w * e[..., 0] + u_ref[..., 0] * np.sin(e[..., 2])
        out[..., 2] = u_ref[..., 1] - w
        return out

    def divergence(self, e: np.ndarray, d: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
        """div_e g exactly, from the MLP's Jacobian (module doc); d does not enter it."""
        e = np.asarray(e, dtype=float)
        shape = np.broadcast_shapes(e.shape[:-1], np.shape(u_ref)[:-1])
        e = np.broadcast_to(e, shape + (3,))
        u = np.broadcast_to(np.asarray(u_ref, dtype=float), shape + (2,))
        corr, jac = self.weights.correction(e, u, jacobian=True)
        if self.command_bounds is not None:   # a saturated command does not vary with e
            c = _corrected(e, u, corr)
            free = (c >= self.command_bounds[0]) & (c <= self.command_bounds[1])
            jac = jac * free[..., :, None]
        return (e[..., 1] * jac[..., 1, 0] - jac[..., 0, 0] - e[..., 0] * jac[..., 1, 1]
                - jac[..., 1, 2])


class IdentifiedLagSystem(_Identified, PurePursuitSystem):
    """An identified unicycle whose actuators lag its controller's command: the error is the
    kinematic one followed by the actuators' controls minus the reference's (e_v, e_w)
    (docs/robots.md). The actuators follow the identified command with a first-order lag
    per channel, ``a' = (u_c(e, u_ref) - a) / tau``, and the robot moves with a + d, the
    constant disturbance after the lag: the odometry's twist measures a + d, and a run's
    actuator state is its twist minus its measured d. (With d before the lag and the twist
    as the state the dynamics are the same, but a rollout's start would draw the twist
    independently of d, which the twist is not: the start's spread of the actuators' own
    state is what is independent of d.) The pure pursuit's plumbing (segment chaining,
    world-frame rollouts) carries the state; the kinematic rates depend on a only, so
    div g = -1/tau_v - 1/tau_w exactly, the trace of the learned field's Jacobian over all
    five coordinates."""

    def _set_gains(self, g: Any) -> None:
        """The lags per channel (tau_v, tau_w) of the robot file's identified section."""
        self.lag = np.asarray(self.config.identified["actuator_lag"], dtype=float)

    def command(self, e: Array, u_ref: Array) -> Array:
        return identified_command(self.weights, e, u_ref, self.command_bounds)

    def divergence(self, e: Array, d: Array, u_ref: Array) -> Array:
        """div_e g = -1/tau_v - 1/tau_w (class doc)."""
        return np.full(np.broadcast_shapes(e.shape[:-1], d.shape[:-1]),
                       -float(np.sum(1.0 / self.lag)))
