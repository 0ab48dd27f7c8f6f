"""The uncertain initial condition: tracking error and constant disturbance.

Default (DESIGN.md): the initial error is Gaussian with a diagonal covariance,
truncated at ``cut`` (3) standard deviations per coordinate; the disturbance is
uniform in +-bounds. The support is a box, so a region the flow cannot reach from
that box has probability exactly zero. Coordinates with zero disturbance bound are
deterministic (d = 0) and are left out of the sampled space.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import product
from typing import Sequence

import numpy as np
from scipy.special import ndtr, ndtri

from density_planner_ros.core.config import ConfigError, SystemConfig


def check_covariance(name: str, cov: np.ndarray) -> None:
    """A finite covariance matrix must be symmetric positive semi-definite (tolerances
    relative to its largest entry); raise a one-line :class:`ConfigError` otherwise."""
    cov = np.asarray(cov, dtype=float)
    scale = float(np.max(np.abs(cov), initial=0.0))
    if scale == 0.0:
        return
    c = cov / scale                     # no overflow in the eigenvalues of huge entries
    if not np.max(np.abs(c - c.T)) <= 1e-6:
        raise ConfigError(f"{name} covariance is not symmetric")
    if not float(np.min(np.linalg.eigvalsh(0.5 * (c + c.T)))) >= -1e-9:
        raise ConfigError(f"{name} covariance is not positive semi-definite")


@dataclass(frozen=True)
class InitialUncertainty:
    """Truncated-Gaussian error around ``mean`` and uniform disturbances."""

    std: tuple[float, ...]
    disturbance_bounds: tuple[float, ...]
    mean: tuple[float, ...] = field(default=())
    cut: float = 3.0

    def __post_init__(self) -> None:
        std = np.asarray(self.std, dtype=float)
        bounds = np.asarray(self.disturbance_bounds, dtype=float)
        mean = np.zeros_like(std) if len(self.mean) == 0 else np.asarray(self.mean, dtype=float)
        if std.ndim != 1 or mean.shape != std.shape:
            raise ConfigError("initial mean and std must be vectors of the error dimension")
        if not (np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ConfigError(f"initial_std must be finite and > 0, got {list(self.std)}")
        if not (np.all(np.isfinite(bounds)) and np.all(bounds >= 0)):
            raise ConfigError(
                f"disturbance_bounds must be finite and >= 0, got {list(self.disturbance_bounds)}")
        if not np.all(np.isfinite(mean)):
            raise ConfigError("initial mean must be finite")
        if not (math.isfinite(self.cut) and self.cut > 0):
            raise ConfigError("truncation cut must be > 0")
        object.__setattr__(self, "mean", tuple(float(v) for v in mean))

    @classmethod
    def from_config(cls, config: SystemConfig, mean: Sequence[float] | None = None
                    ) -> "InitialUncertainty":
        return cls(tuple(config.initial_std), tuple(config.disturbance_bounds),
                   tuple(mean) if mean is not None else ())

    # --------------------------------------------------------------- geometry
    @property
    def error_dim(self) -> int:
        return len(self.std)

    @property
    def disturbance_dim(self) -> int:
        return len(self.disturbance_bounds)

    @property
    def active_disturbances(self) -> np.ndarray:
        """Indices of the disturbance coordinates with a non-zero bound."""
        return np.flatnonzero(np.asarray(self.disturbance_bounds) > 0)

    def error_box(self) -> tuple[np.ndarray, np.ndarray]:
        m, s = np.asarray(self.mean), np.asarray(self.std)
        return m - self.cut * s, m + self.cut * s

    def support_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Box of the augmented (e, d_active) support."""
        lo, hi = self.error_box()
        b = np.asarray(self.disturbance_bounds)[self.active_disturbances]
        return np.concatenate([lo, -b]), np.concatenate([hi, b])

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Augmented samples (n, de + active) -> (e0 (n, de), d (n, dd) with zeros filled in)."""
        de = self.error_dim
        d = np.zeros(z.shape[:-1] + (self.disturbance_dim,))
        d[..., self.active_disturbances] = z[..., de:]
        return z[..., :de], d

    # --------------------------------------------------------------- sampling
    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """n draws (e0, d) from the distribution itself."""
        lo_p, hi_p = ndtr(-self.cut), ndtr(self.cut)
        u = rng.uniform(lo_p, hi_p, size=(n, self.error_dim))
        e0 = np.asarray(self.mean) + np.asarray(self.std) * ndtri(u)
        b = np.asarray(self.disturbance_bounds)
        d = rng.uniform(-1.0, 1.0, size=(n, self.disturbance_dim)) * b
        return e0, d

    def sample_support(self, n: int, rng: np.random.Generator, *, corners: bool = False
                       ) -> np.ndarray:
        """n uniform points of the augmented support box (optionally plus its 2^k corners)."""
        lo, hi = self.support_box()
        z = rng.uniform(lo, hi, size=(n, lo.size))
        if corners:
            corner = np.array(list(product(*zip(lo, hi))))
            z = np.concatenate([corner, z])
        return z

    def log_density(self, e0: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Normalised log density of (e0, d); -inf outside the support."""
        m, s = np.asarray(self.mean), np.asarray(self.std)
        zt = (e0 - m) / s
        log_norm = math.log(ndtr(self.cut) - ndtr(-self.cut))
        lp = np.sum(-0.5 * zt**2 - 0.5 * math.log(2 * math.pi) - np.log(s) - log_norm, axis=-1)
        inside = np.all(np.abs(zt) <= self.cut + 1e-12, axis=-1)
        act = self.active_disturbances
        b = np.asarray(self.disturbance_bounds)[act]
        lp = lp - np.sum(np.log(2 * b))
        inside &= np.all(np.abs(d[..., act]) <= b + 1e-12, axis=-1)
        return np.where(inside, lp, -np.inf)
