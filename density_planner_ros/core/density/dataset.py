"""Trajectory data with Liouville density labels (paper Sec. 4, Eq. 6).

Each trajectory draws an initial error uniformly in the training box (wider than
the default uncertainty), a constant disturbance in the training disturbance box and
one constant reference control within the control limits, then rolls the true
closed loop forward for ``horizon`` Euler steps. Labels are the errors e_t and
log rho_t - log rho_0 = -integral of div_e F. Because the label is a density *ratio*,
the trained network serves any initial distribution inside the box.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from density_planner_ros.core.model.config import SystemConfig
from density_planner_ros.core.model.systems import TrackingSystem


@dataclass
class TrajectoryData:
    """Arrays of one data set. e: (n, T+1, de); logr: (n, T+1)."""

    system: str
    seed: int
    e0: np.ndarray
    d: np.ndarray
    u: np.ndarray
    e: np.ndarray
    logr: np.ndarray
    dt: float

    def __len__(self) -> int:
        return self.e0.shape[0]

    def subset(self, index: slice | np.ndarray) -> "TrajectoryData":
        return TrajectoryData(self.system, self.seed, self.e0[index], self.d[index],
                              self.u[index], self.e[index], self.logr[index], self.dt)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, system=self.system, seed=self.seed, e0=self.e0, d=self.d,
                            u=self.u, e=self.e, logr=self.logr, dt=self.dt)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "TrajectoryData":
        with np.load(path, allow_pickle=False) as z:
            return cls(str(z["system"]), int(z["seed"]), z["e0"], z["d"], z["u"], z["e"],
                       z["logr"], float(z["dt"]))


def generate(config: SystemConfig, n: int, seed: int, *, chunk: int = 5000,
             progress: bool = True) -> TrajectoryData:
    """Simulate ``n`` labelled trajectories of ``config.horizon`` steps (seeded, vectorised)."""
    system = TrackingSystem(config)
    rng = np.random.default_rng(seed)
    box = np.asarray(config.training.error_box)
    dbox = np.asarray(config.training.disturbance_box)
    lo, hi = np.asarray(config.control_low), np.asarray(config.control_high)
    e0 = rng.uniform(-box, box, size=(n, box.size))
    d = rng.uniform(-dbox, dbox, size=(n, dbox.size))
    u = rng.uniform(lo, hi, size=(n, lo.size))
    T = config.horizon
    e = np.empty((n, T + 1, box.size), dtype=np.float32)
    logr = np.empty((n, T + 1), dtype=np.float32)
    with tqdm(total=n, desc=f"simulating {config.system}", unit="traj",
              disable=not progress) as bar:
        for start in range(0, n, chunk):
            sl = slice(start, min(n, start + chunk))
            es, lr = system.error_flow(e0[sl], d[sl], u[sl], T)
            e[sl] = np.swapaxes(es, 0, 1)
            logr[sl] = lr.T
            bar.update(sl.stop - sl.start)
    return TrajectoryData(config.system, seed, e0.astype(np.float32), d.astype(np.float32),
                          u.astype(np.float32), e, logr, config.dt)
