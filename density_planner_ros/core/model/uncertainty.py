"""The uncertain initial condition: tracking error and constant disturbance.

Default (docs/design.md): the initial error is Gaussian with a diagonal covariance,
truncated at ``cut`` standard deviations per coordinate (the system config's
``truncation_sigma``, 5); the disturbance is uniform in +-bounds (``uniform``) or, with
the ``truncated_gaussian`` disturbance model, Gaussian with a standard deviation of
bounds / :data:`DISTURBANCE_CUT` truncated at +-bounds. The support is a box,
so a region the flow cannot reach from that box has probability exactly zero. The
Gaussian mass outside the box, :attr:`InitialUncertainty.excluded_mass`, is what the
truncation leaves out of every estimate; the estimators add it to their upper bounds.
Coordinates with zero disturbance bound are deterministic (d = 0) and are left out of
the sampled space.

The importance estimator works in the unit cube of the support box
(:meth:`InitialUncertainty.from_unit`): there the density is
:meth:`InitialUncertainty.unit_density`, and :meth:`InitialUncertainty.sample_unit`
draws from the distribution itself.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from itertools import product
from typing import Sequence

import numpy as np
from scipy.special import ndtr, ndtri

from density_planner_ros.core.model.config import DISTURBANCE_MODELS, ConfigError, SystemConfig

#: A truncated-Gaussian disturbance's bounds in its standard deviations.
DISTURBANCE_CUT = 3.0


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


def disturbance_abs_quantile(model: str, p: float) -> float:
    """The ``p`` quantile of |d| / bound under a disturbance model: ``p`` for the uniform
    one; for the truncated Gaussian (std bound / DISTURBANCE_CUT, cut at the bound) the
    point x with P(|z| <= x DISTURBANCE_CUT | |z| <= DISTURBANCE_CUT) = p, z standard
    normal."""
    if model not in DISTURBANCE_MODELS:
        raise ConfigError(f"disturbance_model must be one of {list(DISTURBANCE_MODELS)}, "
                          f"got {model!r}")
    if model == "uniform":
        return float(p)
    c = DISTURBANCE_CUT
    return float(ndtri(0.5 + p * (ndtr(c) - 0.5)) / c)


def disturbance_kurtosis(model: str) -> float:
    """E[d^4] / E[d^2]^2 of one disturbance coordinate under a model (scale-free): 9/5 for
    the uniform one; for the normal truncated at c = DISTURBANCE_CUT, with
    m2 = 1 - 2 c phi(c) / Z and m4 = 3 m2 - 2 c^3 phi(c) / Z (Z = 2 Phi(c) - 1; by parts),
    m4 / m2^2 (2.83 at c = 3)."""
    if model not in DISTURBANCE_MODELS:
        raise ConfigError(f"disturbance_model must be one of {list(DISTURBANCE_MODELS)}, "
                          f"got {model!r}")
    if model == "uniform":
        return 1.8
    m2, m4 = _truncated_normal_moments()
    return m4 / m2 ** 2


def _truncated_normal_moments() -> tuple[float, float]:
    """E[z^2], E[z^4] of the standard normal truncated at +-DISTURBANCE_CUT (by parts)."""
    c = DISTURBANCE_CUT
    phi, z = math.exp(-0.5 * c * c) / math.sqrt(2 * math.pi), 2 * float(ndtr(c)) - 1
    m2 = 1 - 2 * c * phi / z
    return m2, 3 * m2 - 2 * c ** 3 * phi / z


def disturbance_second_moment(model: str) -> float:
    """E[d^2] / bound^2 of one disturbance coordinate under a model: 1/3 for the uniform
    one, m2 / DISTURBANCE_CUT^2 for the truncated Gaussian (:func:`disturbance_kurtosis`).
    How a bound is estimated from data: the second moment is the efficient statistic of
    the scale (a tail quantile of a few hundred runs errs by several times more)."""
    if model not in DISTURBANCE_MODELS:
        raise ConfigError(f"disturbance_model must be one of {list(DISTURBANCE_MODELS)}, "
                          f"got {model!r}")
    if model == "uniform":
        return 1.0 / 3.0
    return _truncated_normal_moments()[0] / DISTURBANCE_CUT ** 2


#: truncation of the Gaussian initial error [std per coordinate] when no config says otherwise
DEFAULT_TRUNCATION_SIGMA = 5.0


def excluded_gaussian_mass(cut: float, dims: int) -> float:
    """Mass of a standard ``dims``-variate Gaussian outside the box +-cut per coordinate
    (exact: 1 - (Phi(cut) - Phi(-cut))^dims, computed without cancellation)."""
    tail = 2.0 * float(ndtr(-cut))                 # one coordinate's excluded mass
    return float(-np.expm1(dims * np.log1p(-tail)))


@dataclass(frozen=True)
class InitialUncertainty:
    """Truncated-Gaussian error around ``mean`` and uniform (or truncated-Gaussian)
    disturbances."""

    std: tuple[float, ...]
    disturbance_bounds: tuple[float, ...]
    mean: tuple[float, ...] = field(default=())
    cut: float = DEFAULT_TRUNCATION_SIGMA
    disturbance_model: str = "uniform"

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
        if isinstance(self.cut, bool) or not (isinstance(self.cut, (int, float))
                                              and math.isfinite(self.cut) and self.cut > 0):
            raise ConfigError(f"truncation_sigma must be a number > 0, got {self.cut!r}")
        if self.disturbance_model not in DISTURBANCE_MODELS:
            raise ConfigError(f"disturbance_model must be one of {list(DISTURBANCE_MODELS)}, "
                              f"got {self.disturbance_model!r}")
        object.__setattr__(self, "mean", tuple(float(v) for v in mean))
        object.__setattr__(self, "cut", float(self.cut))

    @classmethod
    def from_config(cls, config: SystemConfig, mean: Sequence[float] | None = None
                    ) -> "InitialUncertainty":
        return cls(tuple(config.initial_std), tuple(config.disturbance_bounds),
                   tuple(mean) if mean is not None else (), config.truncation_sigma,
                   config.disturbance_model)

    @property
    def gaussian_disturbance(self) -> bool:
        return self.disturbance_model == "truncated_gaussian"

    @property
    def excluded_mass(self) -> float:
        """Probability of the untruncated Gaussian error falling outside the support."""
        return excluded_gaussian_mass(self.cut, self.error_dim)

    # --------------------------------------------------------------- geometry
    @property
    def error_dim(self) -> int:
        return len(self.std)

    @property
    def disturbance_dim(self) -> int:
        return len(self.disturbance_bounds)

    @functools.cached_property
    def _arrays(self) -> dict[str, np.ndarray]:
        """The fields as read-only arrays and the boxes made of them, once per distribution
        (an estimate asks for them a few hundred times)."""
        m, s = np.asarray(self.mean), np.asarray(self.std)
        act = np.flatnonzero(np.asarray(self.disturbance_bounds) > 0)
        b = np.asarray(self.disturbance_bounds)[act]
        lo, hi = m - self.cut * s, m + self.cut * s
        out = {"mean": m, "std": s, "active": act, "bounds": np.asarray(self.disturbance_bounds),
               "error_lo": lo, "error_hi": hi,
               "lo": np.concatenate([lo, -b]), "hi": np.concatenate([hi, b])}
        for a in out.values():
            a.setflags(write=False)
        return out

    @property
    def active_disturbances(self) -> np.ndarray:
        """Indices of the disturbance coordinates with a non-zero bound (read only)."""
        return self._arrays["active"]

    def error_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Box of the truncated error (read-only arrays)."""
        return self._arrays["error_lo"], self._arrays["error_hi"]

    def support_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Box of the augmented (e, d_active) support (read-only arrays)."""
        return self._arrays["lo"], self._arrays["hi"]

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
        if self.gaussian_disturbance:
            lo_d, hi_d = ndtr(-DISTURBANCE_CUT), ndtr(DISTURBANCE_CUT)
            u_d = rng.uniform(lo_d, hi_d, size=(n, self.disturbance_dim))
            d = ndtri(u_d) * (b / DISTURBANCE_CUT)
        else:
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

    # ----------------------------------------------------- unit-cube coordinates
    def from_unit(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points u of the unit cube [0, 1]^D -> (e0, d) in the support box."""
        lo, hi = self.support_box()
        return self.split(lo + (hi - lo) * u)

    def unit_density(self, u: np.ndarray) -> np.ndarray:
        """Density of the distribution in the unit-cube coordinates of the support box."""
        lo, hi = self.support_box()
        e0, d = self.split(lo + (hi - lo) * u)
        return np.exp(self.log_density(e0, d)) * float(np.prod(hi - lo))

    def sample_unit(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n draws of the distribution itself, in unit-cube coordinates."""
        de = self.error_dim
        k = de + self.active_disturbances.size
        p = rng.uniform(size=(n, k))
        u = p.copy()
        lo_p, hi_p = ndtr(-self.cut), ndtr(self.cut)
        # truncated normal per error coordinate: its CDF mapped onto [0, 1]
        z = ndtri(lo_p + (hi_p - lo_p) * p[:, :de])
        u[:, :de] = np.clip((z + self.cut) / (2 * self.cut), 0.0, 1.0)
        if self.gaussian_disturbance:
            c = DISTURBANCE_CUT
            z = ndtri(ndtr(-c) + (ndtr(c) - ndtr(-c)) * p[:, de:])
            u[:, de:] = np.clip((z + c) / (2 * c), 0.0, 1.0)
        return u

    def log_density(self, e0: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Normalised log density of (e0, d); -inf outside the support."""
        m, s = self._arrays["mean"], self._arrays["std"]
        zt = (e0 - m) / s
        log_norm = math.log(ndtr(self.cut) - ndtr(-self.cut))
        lp = np.sum(-0.5 * zt**2 - 0.5 * math.log(2 * math.pi) - np.log(s) - log_norm, axis=-1)
        inside = np.all(np.abs(zt) <= self.cut + 1e-12, axis=-1)
        act = self.active_disturbances
        b = self._arrays["bounds"][act]
        if self.gaussian_disturbance:
            sd = b / DISTURBANCE_CUT
            zd = d[..., act] / sd
            log_norm_d = math.log(ndtr(DISTURBANCE_CUT) - ndtr(-DISTURBANCE_CUT))
            lp = lp + np.sum(-0.5 * zd**2 - 0.5 * math.log(2 * math.pi) - np.log(sd)
                             - log_norm_d, axis=-1)
        else:
            lp = lp - np.sum(np.log(2 * b))
        inside &= np.all(np.abs(d[..., act]) <= b + 1e-12, axis=-1)
        return np.where(inside, lp, -np.inf)
