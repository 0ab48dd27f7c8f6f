"""The proposal densities of the importance estimator, in the unit cube of the initial
support: each draws samples (``draw``, or ``place`` from unit-cube points so a mixture can
pick its part with one number) and evaluates its own density (``pdf``), which the
importance weights rho_0 / q divide by, so a sampler and its density must agree.

Used by :class:`~density_planner_ros.core.risk.importance.ImportanceEstimator`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import ndtr, ndtri


class Uniform:
    """The pilot's proposal: uniform over the unit cube."""

    @staticmethod
    def pdf(u: np.ndarray, density: np.ndarray | None = None) -> np.ndarray:
        """1 everywhere (``density``, rho_0 at ``u``, is not needed: :meth:`Proposal.pdf`'s
        signature)."""
        return np.ones(u.shape[0])


class Proposal:
    """A mixture proposal: the defensive share (the distribution itself and uniform, half
    each) and the given (share, component) pairs scaled to the rest; draws samples and weighs
    them (rho_0 / q)."""

    def __init__(self, unc, components: list[tuple[float, Any]], defensive: float):
        self.unc = unc
        self.components = [c for _, c in components]
        share = defensive if components else 1.0
        self.shares = np.array([share / 2, share / 2]
                               + [(1 - share) * f for f, _ in components])

    def pdf(self, u: np.ndarray, density: np.ndarray | None = None) -> np.ndarray:
        """The proposal's density at ``u``; ``density``: rho_0 there, if known."""
        rho = self.unc.unit_density(u) if density is None else density
        q = self.shares[0] * rho + self.shares[1]
        for sh, comp in zip(self.shares[2:], self.components):
            q = q + sh * comp.pdf(u)
        return q

    def weights(self, u: np.ndarray) -> np.ndarray:
        """rho_0 / q at samples ``u`` drawn from this proposal."""
        rho = self.unc.unit_density(u)
        return rho / self.pdf(u, rho)

    def draw(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n samples (their :meth:`weights` are computed apart, chunk by chunk)."""
        counts = np.floor(self.shares * n).astype(int)
        counts[np.argmax(self.shares)] += n - counts.sum()        # exactly n in all
        D = self.unc.support_box()[0].size
        parts = [self.unc.sample_unit(counts[0], rng), rng.uniform(size=(counts[1], D))]
        for k, comp in zip(counts[2:], self.components):
            parts.append(comp.place(rng.uniform(size=k), rng.uniform(size=(k, D))))
        return np.concatenate(parts)


@dataclass(frozen=True)
class BoxMixture:
    """Equal-weight mixture of uniform boxes [lo_k, hi_k] in the unit cube."""

    lo: np.ndarray
    hi: np.ndarray

    def draw(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n random points (uniform over the cube when there are no boxes)."""
        if self.lo.shape[0] == 0:
            return rng.uniform(size=(n, self.lo.shape[1]))
        k = rng.integers(0, self.lo.shape[0], size=n)
        return rng.uniform(self.lo[k], self.hi[k])

    def place(self, pick: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Points from unit-cube points: ``pick`` in [0, 1) chooses the box, ``s`` the spot."""
        k = np.minimum((pick * self.lo.shape[0]).astype(int), self.lo.shape[0] - 1)
        return self.lo[k] + (self.hi[k] - self.lo[k]) * s

    def pdf(self, u: np.ndarray) -> np.ndarray:
        if self.lo.shape[0] == 0:
            return np.ones(u.shape[0])
        inb = np.all((u[:, None, :] >= self.lo) & (u[:, None, :] <= self.hi), axis=2)
        return (inb / np.prod(self.hi - self.lo, axis=1)).mean(axis=1)


class Blend:
    """A mixture of components with fixed shares: ``pick`` chooses the part and is
    rescaled to [0, 1) for it (a box mixture picks its box with it)."""

    def __init__(self, *parts: tuple[float, Any]):
        self.parts = parts
        self.cum = np.cumsum([sh for sh, _ in parts])

    def place(self, pick: np.ndarray, s: np.ndarray) -> np.ndarray:
        k = np.minimum(np.searchsorted(self.cum, pick, side="right"), len(self.parts) - 1)
        lo = np.concatenate([[0.0], self.cum])[k]
        sub = np.clip((pick - lo) / np.asarray([sh for sh, _ in self.parts])[k], 0.0,
                      np.nextafter(1.0, 0.0))
        out = np.empty_like(s)
        for i, (_, comp) in enumerate(self.parts):
            m = k == i
            if m.any():
                out[m] = comp.place(sub[m], s[m])
        return out

    def pdf(self, u: np.ndarray) -> np.ndarray:
        return sum(sh * comp.pdf(u) for sh, comp in self.parts)


@dataclass(frozen=True)
class TruncatedNormal:
    """Product of normals N(mean_k, sd_k^2) truncated to [0, 1], one per coordinate."""

    mean: np.ndarray
    sd: np.ndarray

    def _cdf_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return ndtr(-self.mean / self.sd), ndtr((1 - self.mean) / self.sd)

    def place(self, pick: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Points from unit-cube points ``s`` by the inverse CDF (``pick`` unused)."""
        a, b = self._cdf_bounds()
        return np.clip(self.mean + self.sd * ndtri(a + (b - a) * s), 0.0, 1.0)

    def pdf(self, u: np.ndarray) -> np.ndarray:
        a, b = self._cdf_bounds()
        z = (u - self.mean) / self.sd
        return np.exp(np.sum(-0.5 * z**2 - np.log(self.sd * (b - a)), axis=1)
                      - 0.5 * self.mean.size * math.log(2 * math.pi))

