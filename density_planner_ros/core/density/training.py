"""Training and evaluation of the flow/density network on CPU.

Rows are (trajectory, t) pairs for t = 1..T. The loss is the mean squared error of
e_t and of the log-density ratio, each divided by its spread in the data so both
targets weigh alike. Adam with a one-cycle learning-rate schedule reaches the
accuracy targets (state RMSE <= 1 % of each error coordinate's range,
log-ratio RMSE <= 0.03; docs/figures.md) within half an hour on two cores.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from density_planner_ros.core.model.config import SystemConfig
from density_planner_ros.core.density.dataset import TrajectoryData
from density_planner_ros.core.density.network import ARCHITECTURES, DensityNet, predict_trajectories


@dataclass(frozen=True)
class TrainSettings:
    """Optimiser settings (validated); defaults are what the shipped checkpoints used."""

    epochs: int = 60
    batch_size: int = 2048
    max_lr: float = 3e-3
    weight_decay: float = 0.0
    hidden: int = 128
    layers: int = 3
    seed: int = 0
    threads: int = 1
    arch: str = "time"
    skip: str = "none"

    def __post_init__(self) -> None:
        if self.arch not in ARCHITECTURES:
            raise ValueError(f"arch must be one of {ARCHITECTURES}, got {self.arch!r}")
        if self.epochs < 1 or self.batch_size < 1 or self.hidden < 1 or self.layers < 1:
            raise ValueError("epochs, batch_size, hidden and layers must be >= 1")
        if not (self.max_lr > 0 and math.isfinite(self.max_lr)):
            raise ValueError("max_lr must be a positive number")


def training_arrays(data: TrajectoryData, arch: str) -> tuple[np.ndarray, np.ndarray]:
    """Network inputs X and targets Y.

    ``time``: one row per (trajectory, t), X = (e0, d, u, t), Y = (e_t, log ratio).
    ``trajectory``: one row per trajectory, X = (e0, d, u), Y = (n, T, de+1).
    """
    n, T1, de = data.e.shape
    Y = np.concatenate([data.e[:, 1:], data.logr[:, 1:, None]], axis=2)
    base = np.concatenate([data.e0, data.d, data.u], axis=1)
    if arch == "trajectory":
        return base.astype(np.float32), Y.astype(np.float32)
    t = np.broadcast_to(np.arange(1, T1) * data.dt, (n, T1 - 1)).reshape(-1, 1)
    X = np.concatenate([np.repeat(base, T1 - 1, axis=0), t], axis=1)
    return X.astype(np.float32), Y.reshape(-1, de + 1).astype(np.float32)


def build_network(config: SystemConfig, settings: TrainSettings, train: TrajectoryData
                  ) -> DensityNet:
    """A fresh network whose normalisation comes from the config boxes and the data."""
    net = DensityNet(config.error_dim, config.disturbance_dim, config.control_dim,
                     settings.hidden, settings.layers, settings.arch, config.horizon,
                     settings.skip)
    lo, hi = np.asarray(config.control_low), np.asarray(config.control_high)
    t_max = config.horizon * config.dt
    box = np.asarray(config.training.error_box)
    dbox = np.maximum(np.asarray(config.training.disturbance_box), 1e-9)
    t_col = [t_max / 2] if settings.arch == "time" else []
    in_mean = np.concatenate([np.zeros_like(box), np.zeros_like(dbox), (lo + hi) / 2, t_col])
    # std of a uniform variable on [-a, a] is a / sqrt(3)
    in_std = np.concatenate([box, dbox, (hi - lo) / 2, t_col]) / math.sqrt(3)
    spread_e = np.std(train.e[:, -1] - train.e0, axis=0)
    spread_r = np.std(train.logr[:, -1])
    out_scale = np.concatenate([np.maximum(spread_e, 1e-6), [max(spread_r, 1e-6)]])
    net.set_normalisation(torch.tensor(in_mean, dtype=torch.float32),
                          torch.tensor(in_std, dtype=torch.float32),
                          torch.tensor(out_scale, dtype=torch.float32), t_max)
    return net


def evaluate(net: DensityNet, data: TrajectoryData, config: SystemConfig) -> dict[str, Any]:
    """Held-out accuracy: per-coordinate state RMSE (absolute and % of range), log-ratio RMSE."""
    steps = data.e.shape[1] - 1
    e_hat, r_hat = predict_trajectories(net, data.e0, data.d, data.u, steps, data.dt)
    e_true = data.e[:, 1:].reshape(-1, net.error_dim)
    err = e_hat.reshape(-1, net.error_dim) - e_true
    rmse = np.sqrt(np.mean(err.astype(np.float64) ** 2, axis=0))
    rng = e_true.max(axis=0) - e_true.min(axis=0)
    r_rmse = float(np.sqrt(np.mean((r_hat - data.logr[:, 1:]).astype(np.float64) ** 2)))
    names = config.error_names
    return {
        "trajectories": len(data),
        "rows": int(e_true.shape[0]),
        "state_rmse": {n: float(v) for n, v in zip(names, rmse)},
        "state_range": {n: float(v) for n, v in zip(names, rng)},
        "state_rmse_percent_of_range": {n: float(100 * v / r) for n, v, r in zip(names, rmse, rng)},
        "log_ratio_rmse": r_rmse,
    }


def train(config: SystemConfig, train_data: TrajectoryData, val_data: TrajectoryData,
          settings: TrainSettings, *, progress: bool = True) -> tuple[DensityNet, dict[str, Any]]:
    """Train the paper's network; returns it with validation metrics and timing."""
    torch.manual_seed(settings.seed)
    torch.set_num_threads(settings.threads)
    rng = np.random.default_rng(settings.seed)
    net = build_network(config, settings, train_data)
    X, Y = training_arrays(train_data, settings.arch)
    Xt, Yt = torch.from_numpy(X), torch.from_numpy(Y)
    de = net.error_dim
    resid = (Y[..., :de] - (X[:, None, :de] if settings.arch == "trajectory" else X[:, :de]))
    target_scale = torch.tensor(np.concatenate([np.std(resid.reshape(-1, de), axis=0),
                                                [np.std(Y[..., -1])]]), dtype=torch.float32)
    target_scale = torch.clamp(target_scale, min=1e-6)
    opt = torch.optim.Adam(net.parameters(), lr=settings.max_lr,
                           weight_decay=settings.weight_decay)
    steps_per_epoch = math.ceil(X.shape[0] / settings.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=settings.max_lr,
                                                total_steps=settings.epochs * steps_per_epoch,
                                                pct_start=0.1)
    t0 = time.perf_counter()
    net.train()
    bar = tqdm(total=settings.epochs * steps_per_epoch, desc=f"training {config.system}",
               unit="batch", disable=not progress)
    loss_value = float("nan")
    for _ in range(settings.epochs):
        perm = torch.from_numpy(rng.permutation(X.shape[0]))
        for b in range(steps_per_epoch):
            idx = perm[b * settings.batch_size:(b + 1) * settings.batch_size]
            pred = net(Xt[idx])
            loss = torch.mean(((pred - Yt[idx]) / target_scale) ** 2)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if b % 50 == 0:
                loss_value = float(loss.detach())
                bar.set_postfix(loss=f"{loss_value:.2e}")
            bar.update(1)
    bar.close()
    net.eval()
    train_time = time.perf_counter() - t0
    metrics = evaluate(net, val_data, config)
    metrics.update({"train_time_s": train_time, "final_batch_loss": loss_value,
                    "train_trajectories": len(train_data)})
    return net, metrics
