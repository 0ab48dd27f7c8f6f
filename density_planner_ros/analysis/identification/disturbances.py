"""The disturbance model and the margin of an identified robot: what its recorded runs
say the fitted controller (analysis/identification/fitting.py) leaves unexplained.

* **Disturbance.** The package's disturbance is a constant added to the controls for a
  whole rollout, uniform in a box. Per window of :data:`fitting.NOISE_WINDOW` horizons
  (non-overlapping) the constant d that best explains the recorded errors under the fitted
  controller is found by Gauss-Newton (finite-difference sensitivities, two iterations);
  a run's d is the mean over its windows (shorter windows would take the transients the
  controller model misses, an actuator lag's, for disturbance, and widen the box far
  beyond the robot's); with cmd_vel and a lag, from the commands and twist
  (:func:`command_disturbances`). The model's shape is the one of the runs' kurtosis, its
  bound per coordinate the one with the runs' mean square (the efficient scale: a check's
  late rare events depend on it, and each run gives one draw); the share of held-out runs
  inside its ``1 - (1 - coverage) / 2`` quantile is measured and stated.
* **Residual.** On held-out windows, the position error left after each window's own
  disturbance is fitted, per step: its conformal quantile at the coverage (the part of the
  identification error the disturbance model does not cover). The model's error grows with
  the size of the error it starts from, and a check's rare events come from the tail of
  the initial spread, which typical windows seldom visit; so the margin is the larger of
  that quantile and a start-conditioned one (:func:`start_conditioned_bound`): per held-out
  run the largest error over its windows starting at least ``margin_start_sigma`` initial
  standard deviations away, and the conformal quantile of these per-run scores.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from density_planner_ros.analysis.identification.fitting import (actuator_start, lagged,
                                                                 predict, windows)
from density_planner_ros.analysis.identification.recordings import Run
from density_planner_ros.core.density.calibration import conformal_quantile, position_error
from density_planner_ros.core.model.config import DISTURBANCE_MODELS
from density_planner_ros.core.model.systems import TrackingSystem, wrap_angle
from density_planner_ros.core.model.uncertainty import (disturbance_abs_quantile,
                                                        disturbance_kurtosis,
                                                        disturbance_second_moment)


def fitted_disturbances(system: TrackingSystem, runs: Sequence[Run], length: int,
                        iterations: int = 2, delta: float = 1e-3) -> np.ndarray:
    """Per non-overlapping window of ``length`` steps, the constant disturbance (n, 2) that
    best explains the recorded errors under ``system`` (module doc)."""
    e, u = windows(runs, length, length, lag=lagged(system))
    scale = np.maximum(np.concatenate([r.errors for r in runs]).std(axis=0), 1e-3)
    target = e[:, 1:, :3].transpose(1, 0, 2)                  # (h, n, 3)
    d = np.zeros((len(e), 2))
    for _ in range(iterations):
        base = predict(system, actuator_start(system, e[:, 0], d), u, d)[1:, ..., :3]
        sens = []
        for j in range(2):
            dj = d.copy()
            dj[:, j] += delta
            sens.append((predict(system, actuator_start(system, e[:, 0], dj), u, dj)
                         [1:, ..., :3] - base) / delta)
        S = np.stack(sens, axis=-1) / scale[:, None]             # (h, n, 3, 2)
        r = (target - base)
        r[..., 2] = wrap_angle(r[..., 2])
        r = r / scale
        A = np.einsum("hnij,hnik->njk", S, S)
        b = np.einsum("hnij,hni->nj", S, r)
        d = d + np.linalg.solve(A + 1e-12 * np.eye(2), b[..., None])[..., 0]
    return d


def run_disturbances(system: TrackingSystem, runs: Sequence[Run], length: int) -> np.ndarray:
    """Each run's constant disturbance (n_runs, 2): the mean of its windows' fits
    (:func:`fitted_disturbances` on windows of ``length`` steps)."""
    return np.array([fitted_disturbances(system, [r], min(length, r.steps)).mean(axis=0)
                     for r in runs])


def command_disturbances(runs: Sequence[Run], lag: Sequence[float], dt: float) -> np.ndarray:
    """Each run's constant disturbance (n_runs, 2) from its commands and twist: the
    actuators follow ``m' = (u_c + d - m) / tau`` (the identified loop's lag, m the
    measured controls), so every Euler step gives ``d = tau (m_{k+1} - m_k) / dt + m_k -
    u_c,k``; a run's d is their mean. What the actuators did beyond what they were told,
    from the measurements alone: the controller model's error does not enter it (a
    pose-only fit of a turn-rate offset, which the controller cancels in the pose, takes
    that error for disturbance)."""
    tau = np.asarray(lag, dtype=float)
    return np.array([(tau * (r.twist[1:r.steps + 1] - r.twist[:r.steps]) / dt
                      + r.twist[:r.steps] - r.command).mean(axis=0) for r in runs])


def residual_bound(system: TrackingSystem, runs: Sequence[Run], d: np.ndarray, length: int,
                   coverage: float) -> list[float]:
    """Per step 1..``length``: the split conformal quantile at ``coverage`` of the position
    error between the recorded errors and the model's prediction from the same first error
    under its run's fitted disturbance ``d`` (n_runs, 2), over windows of ``length`` steps:
    what the noise model leaves unexplained."""
    e, u, run_of = windows(runs, length, length, with_runs=True, lag=lagged(system))
    pred = predict(system, actuator_start(system, e[:, 0], d[run_of]), u, d[run_of])[1:, ..., :3]
    err = position_error(system, pred, e[:, 1:, :3].transpose(1, 0, 2))   # (h, n)
    q = conformal_quantile(err.T, coverage)
    return [float(v) for v in np.where(np.isfinite(q), q, err.max(axis=1))]


def start_conditioned_bound(system: TrackingSystem, runs: Sequence[Run], d: np.ndarray,
                            length: int, coverage: float, initial_std: Sequence[float],
                            start_sigma: float) -> tuple[list[float], dict[str, Any]]:
    """Per step 1..``length``: a bound on the model's position error where it is least
    trusted, after large start errors, and its record.

    Windows start at every step of the held-out ``runs``; those whose first kinematic error
    has a Mahalanobis norm (in units of ``initial_std``) of at least ``start_sigma`` count.
    A run's score at step k is the largest error at k over its counting windows (under its
    run's disturbance ``d``, as :func:`residual_bound`), so the runs stay exchangeable
    (overlapping windows of one run are not); the bound is the split conformal quantile at
    ``coverage`` of the scores: a new run's every window from such a start stays within it
    at k with probability at least ``coverage``. Too few counting runs for that quantile:
    the largest score (the record says so); none: every window counts."""
    e, u, run_of = windows(runs, length, 1, with_runs=True, lag=lagged(system))
    z = np.sqrt(((e[:, 0, :3] / np.asarray(initial_std, dtype=float)[:3]) ** 2).sum(axis=1))
    keep = z >= start_sigma
    met = bool(keep.any())
    if not met:
        keep = np.ones_like(keep)
    e, u, run_of = e[keep], u[keep], run_of[keep]
    pred = predict(system, actuator_start(system, e[:, 0], d[run_of]), u, d[run_of])[1:, ..., :3]
    err = position_error(system, pred, e[:, 1:, :3].transpose(1, 0, 2))   # (h, n)
    counted = np.unique(run_of)
    scores = np.array([err[:, run_of == r].max(axis=1) for r in counted])  # (runs, h)
    q = conformal_quantile(scores, coverage)
    finite = bool(np.all(np.isfinite(q)))
    bound = q if finite else scores.max(axis=0)
    record = {"start_sigma": float(start_sigma), "start_sigma_met": met,
              "windows": int(len(run_of)), "runs": int(len(counted)),
              "statistic": (f"{100 * coverage:g}% conformal quantile over runs" if finite
                            else "largest over runs (too few for the quantile)")}
    return [float(v) for v in bound], record


def disturbance_shape(d: np.ndarray) -> tuple[str, float]:
    """(model, kurtosis): which of the package's disturbance models the fitted disturbances
    ``d`` (n, k) have the shape of -- the one whose kurtosis E[d^4] / E[d^2]^2 (scale-free:
    9/5 flat, 2.83 bell-shaped, :func:`disturbance_kurtosis`) is nearer theirs, pooled over
    the coordinates (each about its own zero, as the models are) -- and that kurtosis."""
    m2 = np.mean(d ** 2, axis=0)
    m4 = np.mean(d ** 4, axis=0)
    active = m2 > 0
    if not active.any():
        return "uniform", float("nan")
    kurt = float(np.mean(m4[active] / m2[active] ** 2))
    model = min(DISTURBANCE_MODELS, key=lambda m: abs(disturbance_kurtosis(m) - kurt))
    return model, kurt


def disturbance_model(fit_d: np.ndarray, held_d: np.ndarray, coverage: float
                      ) -> dict[str, Any]:
    """The disturbance model of the fitting runs' ``fit_d`` (module doc): its shape
    (:func:`disturbance_shape`) and, per coordinate, the bound whose model has the fitting
    runs' mean square |d|^2 (:func:`disturbance_second_moment`: the maximum-likelihood
    scale of a Gaussian, the efficient one of either shape); and the share of the held-out
    runs' ``held_d`` inside the model's ``1 - (1 - coverage) / 2`` quantile of |d|, beside
    the fitting runs' split conformal quantile of |d| at that level (the record)."""
    level = 1 - (1 - coverage) / 2
    q = conformal_quantile(np.abs(fit_d), level)
    q = np.where(np.isfinite(q), q, np.abs(fit_d).max(axis=0))
    shape, kurt = disturbance_shape(fit_d)
    bounds = np.sqrt(np.mean(fit_d ** 2, axis=0) / disturbance_second_moment(shape))
    inside = np.all(np.abs(held_d) <= bounds * disturbance_abs_quantile(shape, level), axis=1)
    return {"model": shape, "kurtosis": kurt, "bounds": [float(v) for v in bounds],
            "quantile": [float(v) for v in q], "quantile_level": float(level),
            "coverage_target": float(coverage),
            "fit_runs": int(len(fit_d)), "held_out_runs": int(len(held_d)),
            "held_out_coverage": float(inside.mean()) if len(inside) else float("nan"),
            "fit_mean": [float(v) for v in fit_d.mean(axis=0)],
            "held_out_max_abs": [float(v) for v in np.abs(held_d).max(axis=0)]
            if len(held_d) else []}
