"""Dynamics, controller and closed-form Liouville divergence of both systems."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from density_planner_ros.core.model.config import ConfigError, SystemConfig, load_system_config
from density_planner_ros.core.model.systems import TrackingSystem


def _random_inputs(system: TrackingSystem, n: int, rng):
    cfg = system.config
    e = rng.uniform(-0.5, 0.5, size=(n, cfg.error_dim))
    d = rng.uniform(-0.1, 0.1, size=(n, cfg.disturbance_dim))
    u = rng.uniform(cfg.control_low, cfg.control_high, size=(n, cfg.control_dim))
    return e, d, u


def test_closed_form_divergence_matches_autograd(system_name, rng):
    """div_e F in closed form equals the trace of the autograd Jacobian of an independent
    torch implementation of the world-frame closed loop pulled back to error coordinates."""
    system = TrackingSystem(load_system_config(system_name))
    e, d, u = _random_inputs(system, 64, rng)
    k = system.config.gains
    hz = system.has_z

    def error_rate(ev: torch.Tensor, dv: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        # world frame: reference at origin heading 0, robot from the error (docs/design.md inverse)
        th = -ev[-1]
        c, s = torch.cos(th), torch.sin(th)
        px = -(c * ev[0] - s * ev[1])
        py = -(s * ev[0] + c * ev[1])
        v = uv[0] * torch.cos(ev[-1]) + k["k1"] * ev[0] + dv[0]
        w = uv[-1] + uv[0] * (k["k2"] * ev[1] + k["k3"] * torch.sin(ev[-1])) + dv[-1]
        # time derivative of e = R(th)(p_ref - p), p_ref' = (v_r, 0), th_ref' = w_r
        dpx, dpy = v * c, v * s
        rx, ry = -px, -py
        ex_dot = -s * w * rx + c * w * ry + c * (uv[0] - dpx) + s * (0 - dpy)
        ey_dot = -c * w * rx - s * w * ry - s * (uv[0] - dpx) + c * (0 - dpy)
        parts = [ex_dot, ey_dot]
        if hz:
            vz = uv[1] + k["k4"] * ev[2] + dv[1]
            parts.append(uv[1] - vz)
        parts.append(uv[-1] - w)
        return torch.stack(parts)

    for i in range(e.shape[0]):
        ev = torch.tensor(e[i], dtype=torch.float64)
        dv, uv = torch.tensor(d[i]), torch.tensor(u[i])
        jac = torch.autograd.functional.jacobian(lambda x: error_rate(x, dv, uv), ev)
        rate = error_rate(ev, dv, uv).numpy()
        np.testing.assert_allclose(system.error_dynamics(e[i], d[i], u[i]), rate, atol=1e-10)
        assert system.divergence(e[i], d[i], u[i]) == pytest.approx(float(torch.trace(jac)),
                                                                   abs=1e-9)


def test_error_round_trip(system_name, rng):
    system = TrackingSystem(load_system_config(system_name))
    q_ref = rng.normal(size=(100, system.n))
    e = rng.uniform(-0.5, 0.5, size=(100, system.config.error_dim))
    q = system.state_from_error(e, q_ref)
    np.testing.assert_allclose(system.error(q, q_ref), e, atol=1e-12)


def test_errors_contract_without_disturbance(system_name, rng):
    """With d = 0 the Lyapunov controller drives every error towards zero."""
    system = TrackingSystem(load_system_config(system_name))
    e0, _, u = _random_inputs(system, 500, rng)
    u[:, 0] = np.maximum(u[:, 0], 0.5)  # the heading error is steered through v_ref
    d = np.zeros((500, system.config.disturbance_dim))
    es, _ = system.error_flow(e0, d, u, 500)   # 10 s
    n0 = np.linalg.norm(e0, axis=1)
    n1 = np.linalg.norm(es[-1], axis=1)
    assert np.all(n1 < 0.05 * n0)


def test_appendix_sign_would_diverge_but_design_sign_decays(car_config):
    """docs/design.md: 0.36 m start error at k = (0.5, 0.5, 1), v_ref = 1, w_ref = 0.2 decays."""
    cfg = SystemConfig.from_dict({**car_config.to_dict(), "gains": {"k1": 0.5, "k2": 0.5, "k3": 1.0}})
    system = TrackingSystem(cfg)
    e0 = np.array([[0.36, 0.0, 0.0]])
    es, _ = system.error_flow(e0, np.zeros((1, 2)), np.array([1.0, 0.2]), 500)
    assert np.linalg.norm(es[-1, 0, :2]) < 0.01


def test_world_simulation_matches_error_flow(system_name, rng):
    """Rollouts against a moved and rotated reference give the same errors (equivariance)."""
    system = TrackingSystem(load_system_config(system_name))
    e0, d, u = _random_inputs(system, 50, rng)
    u_one = u[0]
    es, _ = system.error_flow(e0, d, u_one, 50)
    q_ref0 = np.array([3.0, -2.0] + ([1.0] if system.has_z else []) + [0.7])
    q0 = system.state_from_error(e0, q_ref0)
    qs, refs = system.simulate_world(q0, q_ref0, u_one, d, 50)
    np.testing.assert_allclose(system.error(qs, refs[:, None, :]), es, atol=1e-9)


@pytest.mark.parametrize("shared", [True, False])
def test_error_flow_is_the_array_methods_recursion_bitwise(system_name, shared, rng):
    """The error flow runs component by component (the heading's cosine and sine once per
    step); it must be the recursion of the array methods -- controller, Euler step, error,
    divergence -- to the last bit: it is the true system of every ground truth."""
    system = TrackingSystem(load_system_config(system_name))
    e0, d, u = _random_inputs(system, 300, rng)
    u = np.broadcast_to(u[0], u.shape) if shared else u
    es, logr = system.error_flow(e0, d, u[0] if shared else u, 60)
    q = system.state_from_error(e0, np.zeros(e0.shape))
    q_ref = np.zeros(system.n) if shared else np.zeros(e0.shape)
    e, lr = e0, np.zeros(len(e0))
    for k in range(60):
        lr = lr - system.dt * system.divergence(e, d, u)
        q = system.euler_step(q, system.controller_from_error(e, u, d))
        q_ref = system.euler_step(q_ref, u[0] if shared else u)
        e = system.error(q, q_ref)
        assert np.array_equal(es[k + 1], e) and np.array_equal(logr[k + 1], lr), k
    states, _ = system.error_flow(e0, d, u[0] if shared else u, 60, density=False)
    assert np.array_equal(states, es)


def test_config_validation(car_config):
    bad = car_config.to_dict()
    bad["initial_std"] = [0.1, -0.1, 0.05]
    with pytest.raises(ConfigError, match="initial_std"):
        SystemConfig.from_dict(bad)
    bad = car_config.to_dict()
    bad["control_low"] = [3.0, -1.0]
    with pytest.raises(ConfigError, match="control_low"):
        SystemConfig.from_dict(bad)
    with pytest.raises(ConfigError, match="unknown system"):
        load_system_config("boat")


@pytest.mark.parametrize("system_name", ["car", "hovercraft"])
def test_the_nlp_and_the_simulator_share_one_vector_field(system_name, rng):
    """The CasADi expressions the NLP constrains with are the numpy dynamics the robot is
    simulated with, and both are the unicycle (with a climb rate) written out here."""
    import casadi as ca
    system = TrackingSystem(load_system_config(system_name))
    n, m = system.n, system.m
    q = rng.normal(size=(50, n))
    u = rng.normal(size=(50, m))
    Q, U = ca.SX.sym("q", n), ca.SX.sym("u", m)
    f = ca.Function("f", [Q, U], [ca.vertcat(*system.vector_field(
        Q[n - 1], [U[i] for i in range(m)], cos=ca.cos, sin=ca.sin))])
    symbolic = np.stack([np.asarray(f(q[k], u[k])).ravel() for k in range(len(q))])
    by_hand = [u[:, 0] * np.cos(q[:, -1]), u[:, 0] * np.sin(q[:, -1])] + \
        ([u[:, 1]] if n == 4 else []) + [u[:, -1]]
    np.testing.assert_allclose(system.dynamics(q, u), np.stack(by_hand, axis=1), atol=1e-12)
    np.testing.assert_allclose(symbolic, system.dynamics(q, u), atol=1e-12)
