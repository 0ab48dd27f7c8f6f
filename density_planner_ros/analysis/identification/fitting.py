"""Fitting an identified controller to recorded runs, and how well it predicts held-out
runs (its disturbance model and margin: analysis/identification/disturbances.py).

* **Split.** Runs are shuffled with the seed; a fraction is held out (at least one), the
  rest fits. Nothing of a held-out run is used by the fit.
* **Controller.** :class:`~density_planner_ros.core.model.identified.ControllerWeights`
  (a bilinear feedback and a tanh MLP, both started at zero: the fit starts from the
  feedforward loop)
  is trained in torch on windows of ``window`` steps cut every ``stride`` steps from the
  fitting runs: each window is rolled out open loop from its recorded first error with
  the recorded reference controls (the unicycle's world-frame Euler step, as the package's
  closed loops are simulated) under its run's constant disturbance, fitted beside the
  controller (a run's disturbance is not the controller's to explain), and the loss is the mean squared error of the rolled-out
  errors, each coordinate divided by its spread in the data. A multi-step loss fits what a
  check uses (an open-loop prediction over a segment), not one-step differences, which
  odometry noise would dominate. A lagged loop whose runs carry cmd_vel measures the
  controller's output: there the controller is a regression of the commands instead
  (:func:`fit_commands`) and the lags a least-squares fit of the twist
  (:func:`actuator_lags`).
* **Quality.** On held-out runs, from every ``stride``-th step: the k-step open-loop
  prediction error (world-frame position distance and heading difference) for each horizon
  k, of the identified model and of a naive model (the paper's car with its default
  gains), both without disturbance.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from typing import Any, Sequence

import numpy as np
from tqdm import tqdm

from density_planner_ros.analysis.identification.recordings import Run
from density_planner_ros.core.density.calibration import position_error
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.model.identified import (ControllerWeights, controller_inputs,
                                                       linear_features)
from density_planner_ros.core.model.systems import TrackingSystem, wrap_angle
from torch import nn


@dataclass(frozen=True)
class FitSettings:
    """Settings of the fit (module doc)."""

    hidden: int = 32
    layers: int = 2
    epochs: int = 40
    window: int = 25
    stride: int = 5
    batch_size: int = 64
    max_lr: float = 3e-3
    held_out: float = 0.25
    coverage: float = 0.95
    horizons: tuple[int, ...] = (1, 5, 10, 25, 50)
    seed: int = 0
    threads: int = 1
    #: also identify an actuator lag: the error is extended by the measured controls (the
    #: odometry's twist) minus the reference's (module doc)
    actuator_lag: bool = True
    #: the start-conditioned margin's threshold: windows whose first kinematic error is at
    #: least this many initial standard deviations (Mahalanobis norm) from the reference
    margin_start_sigma: float = 2.0
    #: the MLP's look-ahead features (distance [m], time [s]) rows
    #: (:func:`~density_planner_ros.core.model.identified.lookahead_curvatures`): a generic
    #: grid of short and long look-aheads, none of them a controller's own
    lookahead: tuple[tuple[float, float], ...] = ((0.25, 0.0), (0.5, 0.0), (1.0, 0.0),
                                                  (0.0, 0.5), (0.0, 1.0))
    #: L-BFGS iterations of the command regression (a lagged loop with cmd_vel)
    iterations: int = 400
    #: the command regression's weight of a step: 1 + this times its error's squared
    #: Mahalanobis norm in initial standard deviations (the rare events of a check come
    #: from the large-error transients, a few per cent of the steps)
    start_weight: float = 1.0

    def __post_init__(self) -> None:
        for name in ("hidden", "layers", "epochs", "window", "stride", "batch_size", "threads",
                     "iterations"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"{name} must be an integer >= 1, got {v!r}")
        if not 0 < self.held_out < 1:
            raise ConfigError(f"held_out must be in (0, 1), got {self.held_out!r}")
        if not 0.5 <= self.coverage < 1:
            raise ConfigError(f"coverage must be in [0.5, 1), got {self.coverage!r}")
        if not (isinstance(self.margin_start_sigma, (int, float))
                and 0 <= self.margin_start_sigma < 5):
            raise ConfigError(f"margin_start_sigma must be a number in [0, 5), got "
                              f"{self.margin_start_sigma!r}")
        if not (self.max_lr > 0 and math.isfinite(self.max_lr)):
            raise ConfigError("max_lr must be a positive number")
        if not self.horizons or any(not isinstance(h, int) or h < 1 for h in self.horizons):
            raise ConfigError("horizons must be integers >= 1")
        if any(len(r) != 2 or min(r) < 0 or sum(r) <= 0 for r in self.lookahead):
            raise ConfigError(f"lookahead rows are (distance >= 0, time >= 0), not both 0, got "
                              f"{self.lookahead!r}")
        if not (self.start_weight >= 0 and math.isfinite(self.start_weight)):
            raise ConfigError(f"start_weight must be a number >= 0, got {self.start_weight!r}")


def split_runs(runs: Sequence[Run], held_out: float, seed: int) -> tuple[list[Run], list[Run]]:
    """(fitting runs, held-out runs): a seeded shuffle, at least one of each."""
    order = np.random.default_rng(seed).permutation(len(runs))
    n_held = min(len(runs) - 1, max(1, round(held_out * len(runs))))
    held = sorted(order[:n_held])
    fit = sorted(order[n_held:])
    return [runs[i] for i in fit], [runs[i] for i in held]


def windows(runs: Sequence[Run], length: int, stride: int, with_runs: bool = False,
            lag: bool = False) -> tuple[np.ndarray, ...]:
    """Windows of ``length`` steps every ``stride`` steps: errors (n, length+1, 3; with
    ``lag`` 5, :meth:`Run.lag_errors`: only a window's first extra coordinates are against
    its own step's control, so compare the kinematic part after it) and reference controls
    (n, length, 2) (and with ``with_runs`` the index of each window's run)."""
    es, us, ids = [], [], []
    for i, r in enumerate(runs):
        err = r.lag_errors() if lag else r.errors
        for s in range(0, r.steps - length + 1, stride):
            es.append(err[s:s + length + 1])
            us.append(r.u_ref[s:s + length])
            ids.append(i)
    if not es:
        raise ConfigError(f"no run is {length} steps long")
    out = (np.asarray(es, dtype=float), np.asarray(us, dtype=float))
    return out + (np.asarray(ids),) if with_runs else out


# ------------------------------------------------------------------------ prediction
def lagged(system: TrackingSystem) -> bool:
    """Whether the system's error carries an actuator state after the kinematic error."""
    return system.config.error_dim > system.n


def actuator_start(system: TrackingSystem, e0: np.ndarray, d: np.ndarray) -> np.ndarray:
    """A window's first error as the model's state: for a lagged loop the measured twist
    minus the run's disturbance ``d`` (n, 2) in the actuator coordinates (the actuators'
    own controls; the robot moves with them plus d, :class:`IdentifiedLagSystem`)."""
    if not lagged(system):
        return e0
    out = np.array(e0, dtype=float, copy=True)
    out[:, system.n:] -= d
    return out


def predict(system: TrackingSystem, e0: np.ndarray, u: np.ndarray,
            d: np.ndarray | None = None) -> np.ndarray:
    """Open-loop errors (h+1, n, de) from ``e0`` (n, de) under per-step reference controls
    ``u`` (n, h, 2) and constant disturbances ``d`` (n, 2; zero when None), one
    :meth:`TrackingSystem.error_flow` step at a time (the controls may change every step:
    the errors pass from one to the next as from segment to segment,
    :meth:`TrackingSystem.next_segment_errors`)."""
    n, h = u.shape[0], u.shape[1]
    d = np.zeros((n, 2)) if d is None else d
    out = np.empty((h + 1,) + e0.shape)
    out[0] = e0
    e = e0
    for k in range(h):
        if k:
            e = system.next_segment_errors(out[k], u[:, k - 1], u[:, k])
        out[k + 1] = system.error_flow(e, d, u[:, k], 1, density=False)[0][1]
    return out


def prediction_errors(system: TrackingSystem, runs: Sequence[Run], horizons: Sequence[int],
                      stride: int) -> dict[str, dict[str, float]]:
    """Per horizon k: RMSE, median and 95th percentile of the k-step open-loop position
    error [m] and the RMSE of the heading error [rad], from every ``stride``-th step of
    ``runs`` (module doc)."""
    out = {}
    for h in horizons:
        try:
            e, u = windows(runs, h, stride, lag=lagged(system))
        except ConfigError:
            continue
        pred = predict(system, e[:, 0], u)[-1][:, :3]
        pos = position_error(system, pred, e[:, -1, :3])
        head = wrap_angle(pred[:, 2] - e[:, -1, 2])
        out[str(h)] = {"windows": int(len(pos)), "position_rmse": float(np.sqrt(np.mean(pos ** 2))),
                       "position_median": float(np.median(pos)),
                       "position_p95": float(np.percentile(pos, 95)),
                       "heading_rmse": float(np.sqrt(np.mean(head ** 2)))}
    return out


# ------------------------------------------------------------------------ torch fit
#: Windows of the disturbance fit, in horizons.
NOISE_WINDOW = 4
#: Weight of the runs' disturbances' squared size in the loss [1/(m/s)^2]: a weak pull
#: to zero that settles their common part (which the controller's bias also explains).
DISTURBANCE_PRIOR = 1e-2
#: The bilinear gains' (and the lags') learning rate, in multiples of the MLP's.
BILINEAR_LR = 10.0
#: The lags' start [s] in the fit.
LAG_START = 0.05


def _torch_step(e: Any, u_ref: Any, v: Any, w: Any, dt: float) -> Any:
    """One world-frame Euler step of the robot (moving with v, w) and the reference from the
    reference at the origin, the error after it (the arithmetic of
    TrackingSystem.error_flow, in torch)."""
    import torch  # heavy optional dependency: only the fit trains
    th = -e[:, 2]
    c, s = torch.cos(th), torch.sin(th)
    px = -(c * e[:, 0] - s * e[:, 1])
    py = -(s * e[:, 0] + c * e[:, 1])
    px = px + dt * v * c
    py = py + dt * v * s
    th = th + dt * w
    dx, dy = dt * u_ref[:, 0] - px, -py
    c, s = torch.cos(th), torch.sin(th)
    dth = dt * u_ref[:, 1] - th
    return torch.stack([c * dx + s * dy, -s * dx + c * dy,
                        torch.remainder(dth + math.pi, 2 * math.pi) - math.pi], dim=1)


def _twist_windows(runs: Sequence[Run], settings: FitSettings) -> tuple[np.ndarray, np.ndarray]:
    """The measured controls (the odometry's twist) of the fit's windows (n, window+1, 2)
    and the inverse spread of the actuator state (2,), its loss weights."""
    tw = np.asarray([r.twist[s:s + settings.window + 1] for r in runs
                     for s in range(0, r.steps - settings.window + 1, settings.stride)])
    scale = np.maximum(np.concatenate([r.lag_errors()[:, 3:] for r in runs]).std(axis=0), 1e-3)
    return tw, 1.0 / scale


def commanded(runs: Sequence[Run]) -> bool:
    """Whether every run carries the command (cmd_vel) of each of its steps."""
    return all(r.command is not None for r in runs)


def _command_windows(runs: Sequence[Run], settings: FitSettings) -> np.ndarray:
    """The recorded commands of the fit's windows' steps (n, window, 2)."""
    return np.asarray([r.command[s:s + settings.window] for r in runs
                       for s in range(0, r.steps - settings.window + 1, settings.stride)])


def _lag_targets(runs: Sequence[Run], settings: FitSettings) -> tuple[Any, Any, Any]:
    """With an actuator lag, the fit's tensors of the windows' measured controls, their
    inverse scales (:func:`_twist_windows`) and the recorded commands (None without
    cmd_vel); all None without a lag. A lagged robot's recorded command is the controller's
    own output; a robot without a lag moves with its command, disturbance included: no
    separate label."""
    import torch  # heavy optional dependency: only the fit trains
    if not settings.actuator_lag:
        return None, None, None
    tw, inv_a = (torch.tensor(a) for a in _twist_windows(runs, settings))
    cmd = torch.tensor(_command_windows(runs, settings)) if commanded(runs) else None
    return tw, inv_a, cmd


def _command_loss(correction: Any, E: Any, U: Any, C: Any, inv_a: Any) -> Any:
    """The mean squared scaled difference between the controller's command at the recorded
    errors E (n, h+1, 3) under the controls U (n, h, 2) and the recorded commands C
    (n, h, 2): with an actuator lag the controller's output is measured (cmd_vel, before
    the lag), so it is fitted as a regression too, at every recorded error (a run's
    transient included), not only through the rolled-out pose."""
    import torch  # heavy optional dependency: only the fit trains
    e, u = E[:, :-1].reshape(-1, 3), U.reshape(-1, 2)
    corr = correction(e, u)
    cmd = torch.stack([u[:, 0] * torch.cos(e[:, 2]) + corr[:, 0], u[:, 1] + corr[:, 1]], dim=1)
    return torch.mean(((cmd - C.reshape(-1, 2)) * inv_a) ** 2)


def _window_loss(correction: Any, E: Any, U: Any, d: Any, inv: Any,
                 twist: tuple[Any, Any, Any] | None, dt: float) -> Any:
    """The mean over a batch's windows and steps of the squared scaled error between the
    open-loop rollout from each window's first recorded error and the recorded errors
    (E (n, h+1, 3), controls U (n, h, 2), the runs' disturbances d (n, 2)). With ``twist``
    = (the windows' measured controls (n, h+1, 2), their inverse scales, the lags tau) the
    robot moves with its actuators' output, which follows the command plus d with the lag,
    started at the measured controls and also compared with them."""
    import torch  # heavy optional dependency: only the fit trains
    e, h = E[:, 0], U.shape[1]
    a = twist[0][:, 0] if twist is not None else None
    loss = 0.0
    for k in range(h):
        uk = U[:, k]
        corr = correction(e, uk)
        cmd = torch.stack([uk[:, 0] * torch.cos(e[:, 2]) + corr[:, 0],
                           uk[:, 1] + corr[:, 1]], dim=1) + d
        if twist is not None:
            tw, inv_a, tau = twist
            e = _torch_step(e, uk, a[:, 0], a[:, 1], dt)
            a = a + dt * (cmd - a) / tau
            loss = loss + torch.mean(((a - tw[:, k + 1]) * inv_a) ** 2)
        else:
            e = _torch_step(e, uk, cmd[:, 0], cmd[:, 1], dt)
        diff = e - E[:, k + 1]
        diff = torch.cat([diff[:, :2], torch.remainder(diff[:, 2:] + math.pi,
                                                       2 * math.pi) - math.pi], dim=1)
        loss = loss + torch.mean((diff * inv) ** 2)
    return loss / h


def _controller_modules(settings: FitSettings) -> tuple[Any, Any]:
    """The controller's MLP (its last layer zero: the fit starts at the nominal controller)
    and its bilinear correction (zero), in float64, drawn from torch's generator."""
    import torch  # heavy optional dependency: only the fit trains
    mods: list[nn.Module] = []
    width = 5 + 2 * len(settings.lookahead)
    for _ in range(settings.layers):
        mods += [nn.Linear(width, settings.hidden), nn.Tanh()]
        width = settings.hidden
    mods.append(nn.Linear(width, 2))
    net = nn.Sequential(*mods).double()
    with torch.no_grad():
        net[-1].weight.zero_()
        net[-1].bias.zero_()
    bilinear = nn.Linear(9 + 3 * len(settings.lookahead), 2, bias=False).double()
    with torch.no_grad():
        bilinear.weight.zero_()
    return net, bilinear


def _input_scales(config: SystemConfig, e: np.ndarray, u: np.ndarray, settings: FitSettings
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(in_mean, in_std) of the MLP's inputs: the errors about zero by their spread in the
    data, the controls by the limits' uniform spread, the look-ahead features about zero
    by their spread (:func:`~density_planner_ros.core.model.identified.controller_inputs`)."""
    lo, hi = np.asarray(config.control_low, float), np.asarray(config.control_high, float)
    x, _ = controller_inputs(e, u, np.asarray(settings.lookahead, dtype=float).reshape(-1, 2))
    feats = np.maximum(x[:, 5:].std(axis=0), 1e-3)
    in_mean = np.concatenate([np.zeros(3), (lo + hi) / 2, np.zeros(feats.size)])
    in_std = np.concatenate([np.maximum(e.std(axis=0), 1e-3), (hi - lo) / 2 / math.sqrt(3),
                             feats])
    return in_mean, in_std


def _torch_correction(net: Any, bilinear: Any, in_mean: np.ndarray, in_std: np.ndarray,
                      lookahead: np.ndarray) -> Any:
    """The (dv, domega) of :meth:`ControllerWeights.correction` in torch, for the fit."""
    import torch  # heavy optional dependency: only the fit trains
    mean_t, std_t = torch.tensor(in_mean), torch.tensor(in_std)

    def correction(e: Any, uk: Any) -> Any:
        x, _ = controller_inputs(e, uk, lookahead, xp=torch)
        return net((x - mean_t) / std_t) + bilinear(linear_features(e, uk, x, xp=torch))
    return correction


def _weights(net: Any, bilinear: Any, in_mean: np.ndarray, in_std: np.ndarray,
             lookahead: np.ndarray) -> ControllerWeights:
    linears = [m for m in net if isinstance(m, nn.Linear)]
    return ControllerWeights(tuple(m.weight.detach().numpy().copy() for m in linears),
                             tuple(m.bias.detach().numpy().copy() for m in linears),
                             in_mean, in_std, np.ones(2), bilinear.weight.detach().numpy().copy(),
                             lookahead)


def actuator_lags(runs: Sequence[Run], dt: float) -> np.ndarray:
    """(tau_v, tau_w) [s] of first-order actuators ``m' = (u_c + d - m) / tau`` from the
    runs' measured controls m (the odometry's twist) and commands u_c, each run with its
    own constant d: per channel the least-squares slope alpha = dt / tau of
    ``m_{k+1} - m_k = alpha (u_c,k - m_k) + alpha d`` with one intercept per run (what the
    robot's actuators did, measured: no controller model enters it)."""
    num, den = np.zeros(2), np.zeros(2)
    for r in runs:
        y = r.twist[1:r.steps + 1] - r.twist[:r.steps]
        x = r.command - r.twist[:r.steps]
        x, y = x - x.mean(axis=0), y - y.mean(axis=0)
        num += (x * y).sum(axis=0)
        den += (x * x).sum(axis=0)
    alpha = num / np.maximum(den, 1e-300)
    if np.any(alpha <= 0) or np.any(alpha > 1):
        raise ConfigError(f"the recorded twist does not follow cmd_vel as a first-order lag "
                          f"of at least one step (slope dt/tau {alpha.tolist()})")
    return dt / alpha


def fit_commands(config: SystemConfig, runs: Sequence[Run], settings: FitSettings,
                 progress: bool = True) -> tuple[ControllerWeights, dict[str, Any]]:
    """A lagged loop whose runs carry cmd_vel: the controller is a regression of the
    recorded commands on the recorded errors and reference controls at every step (full
    batch, L-BFGS, each step weighted by ``1 + start_weight z^2``, z its error's
    Mahalanobis norm in initial standard deviations), the lags a least-squares fit of the
    twist to the commands (:func:`actuator_lags`). The controller's output is measured, so
    no rollout needs to explain it: the regression reaches the transients from large
    initial errors, which a check's rare events come from, as closely as the steady state."""
    import torch  # heavy optional dependency: only the fit trains
    torch.manual_seed(settings.seed)
    torch.set_num_threads(settings.threads)
    t0 = time.perf_counter()
    e = np.concatenate([r.errors[:r.steps] for r in runs])
    u = np.concatenate([r.u_ref for r in runs])
    c = np.concatenate([r.command for r in runs])
    lookahead = np.asarray(settings.lookahead, dtype=float).reshape(-1, 2)
    in_mean, in_std = _input_scales(config, e, u, settings)
    net, bilinear = _controller_modules(settings)
    correction = _torch_correction(net, bilinear, in_mean, in_std, lookahead)
    z2 = ((e / np.asarray(config.initial_std, dtype=float)[:3]) ** 2).sum(axis=1)
    w = torch.tensor(1.0 + settings.start_weight * z2)[:, None]
    E, U, C = torch.tensor(e), torch.tensor(u), torch.tensor(c)
    ff = torch.stack([U[:, 0] * torch.cos(E[:, 2]), U[:, 1]], dim=1)
    inv = torch.tensor(1.0 / np.maximum(c.std(axis=0), 1e-3))
    opt = torch.optim.LBFGS([*net.parameters(), *bilinear.parameters()], lr=1.0,
                            max_iter=settings.iterations, history_size=50,
                            line_search_fn="strong_wolfe", tolerance_grad=1e-12,
                            tolerance_change=1e-15)
    losses: list[float] = []

    def closure() -> Any:
        opt.zero_grad(set_to_none=True)
        loss = torch.mean(w * ((ff + correction(E, U) - C) * inv) ** 2)
        loss.backward()
        losses.append(float(loss.detach()))
        return loss

    opt.step(closure)
    lag = actuator_lags(runs, config.dt)
    log = {"method": "command regression (L-BFGS) and least-squares lags", "samples": int(len(E)),
           "iterations": settings.iterations, "evaluations": len(losses),
           "final_loss": losses[-1], "first_loss": losses[0],
           "fit_time_s": time.perf_counter() - t0,
           "actuator_lag": [float(v) for v in lag], "commands_fitted": True,
           "lookahead": lookahead.tolist()}
    return _weights(net, bilinear, in_mean, in_std, lookahead), log


def fit_controller(config: SystemConfig, runs: Sequence[Run], settings: FitSettings,
                   progress: bool = True) -> tuple[ControllerWeights, dict[str, Any]]:
    """Train the controller MLP on windows of ``runs`` (module doc); with
    ``settings.actuator_lag`` also the lags, reported as ``actuator_lag`` [s] (tau_v,
    tau_w). A lagged loop whose runs carry cmd_vel is fitted by :func:`fit_commands`; the
    rollout fit reads the raw inputs only (no look-ahead features: its few hundred gradient
    steps through rollouts fit a wider input layer worse on a small data set, 3x the
    50-step error of the raw inputs on test_identification's Kanayama runs)."""
    if settings.actuator_lag and commanded(runs):
        return fit_commands(config, runs, settings, progress)
    settings = replace(settings, lookahead=())
    import torch  # heavy optional dependency: only the fit trains
    torch.manual_seed(settings.seed)
    torch.set_num_threads(settings.threads)
    rng = np.random.default_rng(settings.seed)
    lag = settings.actuator_lag
    e_np, u_np, run_of = windows(runs, settings.window, settings.stride, with_runs=True)
    TW, inv_a, C = _lag_targets(runs, settings)
    # the lags' excess over dt, in log (tau = dt + exp(.) >= dt: the Euler step is stable),
    # started at LAG_START
    log_tau = torch.full((2,), math.log(LAG_START - config.dt), dtype=torch.float64,
                         requires_grad=True)
    all_e = np.concatenate([r.errors for r in runs])
    e_scale = np.maximum(all_e.std(axis=0), 1e-3)
    lookahead = np.asarray(settings.lookahead, dtype=float).reshape(-1, 2)
    in_mean, in_std = _input_scales(config, np.concatenate([r.errors[:r.steps] for r in runs]),
                                    np.concatenate([r.u_ref for r in runs]), settings)
    net, bilinear = _controller_modules(settings)
    inv = torch.tensor(1.0 / e_scale)
    E, U = torch.tensor(e_np), torch.tensor(u_np)
    # each run's own constant disturbance, fitted beside the controller, so that the
    # controller does not absorb the disturbances of the few runs it sees
    D = torch.zeros((len(runs), 2), dtype=torch.float64, requires_grad=True)
    R = torch.from_numpy(run_of)
    # the bilinear gains are O(1) and few: a larger step, so the few hundred steps of a
    # small data set reach them
    groups = [{"params": [*net.parameters(), D], "lr": settings.max_lr},
              {"params": list(bilinear.parameters()) + ([log_tau] if lag else []),
               "lr": BILINEAR_LR * settings.max_lr}]
    opt = torch.optim.Adam(groups)
    batches = math.ceil(len(E) / settings.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=[g["lr"] for g in groups],
                                                total_steps=settings.epochs * batches,
                                                pct_start=0.1)

    correction = _torch_correction(net, bilinear, in_mean, in_std, lookahead)
    t0 = time.perf_counter()
    losses = []
    bar = tqdm(total=settings.epochs, desc="fitting the controller", unit="epoch",
               disable=not progress)
    for _ in range(settings.epochs):
        perm = torch.from_numpy(rng.permutation(len(E)))
        total = 0.0
        for b in range(batches):
            idx = perm[b * settings.batch_size:(b + 1) * settings.batch_size]
            twist = (TW[idx], inv_a, config.dt + torch.exp(log_tau)) if lag else None
            loss = _window_loss(correction, E[idx], U[idx], D[R[idx]], inv, twist, config.dt)
            loss = loss + DISTURBANCE_PRIOR * torch.mean(D[R[idx]] ** 2)
            if C is not None:
                loss = loss + _command_loss(correction, E[idx], U[idx], C[idx], inv_a)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / len(E))
        bar.set_postfix(loss=f"{losses[-1]:.3e}")
        bar.update(1)
    bar.close()
    weights = _weights(net, bilinear, in_mean, in_std, lookahead)
    log = {"windows": int(len(E)), "epochs": settings.epochs, "final_loss": losses[-1],
           "first_loss": losses[0], "fit_time_s": time.perf_counter() - t0}
    log["lookahead"] = []
    if lag:
        log["actuator_lag"] = [float(v) for v in config.dt + torch.exp(log_tau).detach()]
    log["commands_fitted"] = C is not None
    return weights, log


def settings_dict(settings: FitSettings) -> dict[str, Any]:
    out = asdict(settings)
    out["horizons"] = list(settings.horizons)
    out["lookahead"] = [list(r) for r in settings.lookahead]
    return out


def settings_from_dict(stored: dict[str, Any]) -> FitSettings:
    """The settings :func:`settings_dict` stored (a file written before the look-ahead
    features existed fitted without them)."""
    stored = dict(stored)
    stored["horizons"] = tuple(stored["horizons"])
    stored["lookahead"] = tuple(tuple(r) for r in stored.get("lookahead", ()))
    return FitSettings(**stored)
