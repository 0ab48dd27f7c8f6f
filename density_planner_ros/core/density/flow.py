"""Flow models behind the estimators: the learned network or the exact closed loop.

Both push augmented samples (e0, d) through one segment of constant reference
control and return the errors and log-density ratios at every step. With
:class:`ExactFlow` the estimators' own error can be measured apart from the network's.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from density_planner_ros.core.model import names
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.density.margins import (CalibrationBounds, calibration_bounds,
                                                      segment_rows)
from density_planner_ros.core.model.identified import identification_margin
from density_planner_ros.core.model.systems import TrackingSystem

if TYPE_CHECKING:
    from density_planner_ros.core.density.network import LoadedModel


@dataclass(frozen=True)
class Push:
    """Result of one segment push: e (steps+1, n, de), log ratio (steps+1, n)."""

    e: np.ndarray
    log_ratio: np.ndarray


class FlowModel(Protocol):
    """Maps (e0, d, u_ref) to errors and log-density ratios over ``steps`` Euler steps."""

    name: str
    config: SystemConfig

    @property
    def horizon(self) -> int: ...

    def domain_violation(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray
                         ) -> tuple[str, str] | None:
        """(kind, why) when these inputs are outside what the model is valid for, kind one
        of ``initial_errors``, ``disturbances``, ``controls``; None when inside. ``u_ref``:
        one control (m,) or several (k, m) (a violation of any of them)."""

    def outside_errors(self, e: np.ndarray) -> np.ndarray:
        """(n,) which samples' errors lie outside what the model is valid for (the network's
        training box); an estimator may stop following those and bound their mass."""

    def margin(self, steps: int, controls: np.ndarray | None = None) -> np.ndarray | None:
        """Calibrated bound [m] on the model's position error at steps 1..steps: (2, steps),
        row 0 for a plan's first segment, row 1 for the later (chained) ones, or (N, steps)
        one row per segment of the plan; None when the model carries no calibration.
        ``controls`` (N, m): the plan's reference controls, where the bound depends on them
        (a network's bound by reference speed)."""

    def push(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray, steps: int) -> Push: ...

    def push_at(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray, at: np.ndarray
                ) -> np.ndarray:
        """Errors (len(at), n, de) at the 1-based steps ``at`` only, no log ratios."""


class ExactFlow:
    """The true closed-loop error flow (world-frame Euler) with the Liouville quadrature."""

    name = "exact"

    def __init__(self, config: SystemConfig):
        self.config = config
        self.system = TrackingSystem(config)

    @property
    def horizon(self) -> int:
        return 10**6

    def domain_violation(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray
                         ) -> tuple[str, str] | None:
        return None

    def outside_errors(self, e: np.ndarray) -> np.ndarray:
        return np.zeros(e.shape[0], dtype=bool)

    def margin(self, steps: int, controls: np.ndarray | None = None) -> np.ndarray | None:
        """The exact flow of the robot's model has no error of its own; an identified
        model's identification error (its held-out residual) is what remains."""
        return identification_margin(self.config, steps)

    def push(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray, steps: int) -> Push:
        es, lr = self.system.error_flow(e0, d, u_ref, steps)
        return Push(es, lr)

    def push_at(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray, at: np.ndarray
                ) -> np.ndarray:
        es, _ = self.system.error_flow(e0, d, u_ref, int(at.max()), density=False)
        return es[at]


def _network():
    """:mod:`density_planner_ros.core.density.network`, imported on first use (see
    :class:`NetworkFlow`)."""
    from density_planner_ros.core.density import network  # torch: NetworkFlow's doc
    return network


class NetworkFlow:
    """The trained network: one batched forward pass over all steps of a segment.

    The network module (and torch, about 2.5 s of CPU to import) is loaded when a network
    flow is first made, not with this module: the exact flow, the results and the
    estimators' interfaces serve processes that never load a network (the replanner, the
    simulator) without it."""

    name = "network"

    def __init__(self, model: LoadedModel, config: SystemConfig):
        import torch  # the class doc: torch only once a network flow exists
        self.model = model
        self.config = config
        self._fingerprint: str | None = None
        #: the calibration's parsed bounds per number of steps (:meth:`_calibrated`)
        self._bounds: dict[int, CalibrationBounds] = {}
        torch.set_num_threads(1)  # estimators run beside numpy/qhull on 2 cores
        model.net.warm_fused()    # before the first check, not in it

    @classmethod
    def from_checkpoint(cls, config: SystemConfig, path: str | Path | None = None,
                        arch: str = "trajectory") -> "NetworkFlow":
        """The given checkpoint, or the robot's own of architecture ``arch`` (its robot
        file's ``network``; a checkpoint of another shape is refused)."""
        if path is not None:
            return cls(_network().load_checkpoint(Path(path), config), config)
        file = config.checkpoint_path(arch)
        if file is None:
            raise ConfigError(f"the {config.system} robot file names no {arch} network "
                              f"(network.{arch}): use the exact flow, or train one and name "
                              f"its checkpoint there")
        model = _network().load_checkpoint(file, config)
        shape = config.network.get(arch)
        if shape is not None:
            net = model.net
            for key, want, got in (("hidden", shape.hidden, net.hidden),
                                   ("layers", shape.layers, net.layers),
                                   ("skip", shape.skip, net.skip)):
                if want != got:
                    raise ConfigError(f"network.{arch}.{key}: the robot file says {want!r}, "
                                      f"its checkpoint {file} has {got!r}")
        return cls(model, config)

    @property
    def horizon(self) -> int:
        return self.model.horizon

    _TOL = 1e-9

    def outside_errors(self, e: np.ndarray) -> np.ndarray:
        box = self.__dict__.get("_box")
        if box is None:               # the training box + tolerance, once (every segment)
            box = self._box = np.asarray(self.model.config["training"]["error_box"]) + self._TOL
        return np.any(np.abs(e) > box, axis=-1)

    def domain_violation(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray
                         ) -> tuple[str, str] | None:
        tr = self.model.config["training"]
        box, dbox = np.asarray(tr["error_box"]), np.asarray(tr["disturbance_box"])
        lo, hi = np.asarray(self.model.config["control_low"]), np.asarray(self.model.config["control_high"])
        tol = self._TOL
        if e0.size and np.any(self.outside_errors(e0)):
            frac = float(np.mean(self.outside_errors(e0)))
            return "initial_errors", (f"{100 * frac:.1f}% of the initial errors lie outside the "
                                      f"network's training box +-{box.tolist()}")
        if d.size and np.any(np.abs(d) > dbox + tol):
            return "disturbances", f"disturbances outside the network's training box +-{dbox.tolist()}"
        u = np.asarray(u_ref)
        if np.any(u < lo - tol) or np.any(u > hi + tol):
            return "controls", (f"reference control {u.tolist()} outside the control limits "
                                f"{lo.tolist()}..{hi.tolist()}")
        return None

    def margin(self, steps: int, controls: np.ndarray | None = None) -> np.ndarray | None:
        """The per-step position-error quantiles of the checkpoint's calibration (None when
        it has none; measured by :mod:`density_planner_ros.core.density.calibration`), plus
        an identified robot's identification margin (:func:`identification_margin`).

        With the plan's ``controls`` and a calibration kept by reference speed, segment k
        takes the bound of its speed floor: the lowest reference speed of segments 0..k
        (a segment's error depends on the controls up to it, not on later ones, so a plan
        that slows down at its end keeps the tighter bound before). Then one row per
        segment (N, steps), where the segments' bounds differ; else the two rows."""
        ident = identification_margin(self.config, steps)
        cal = self._calibrated(steps, controls)
        if cal is None or ident is None:
            return None
        # the network's error to the model plus the model's error to the robot: the
        # triangle inequality, so the sum bounds the network's error to the robot
        return cal + segment_rows(ident, cal.shape[0])

    def _calibrated(self, steps: int, controls: np.ndarray | None) -> np.ndarray | None:
        """The calibration's bounds for :meth:`margin`: (2, steps), or (N, steps) by segment."""
        bounds = self._bounds.get(steps)
        if bounds is None:              # parsed once per horizon: every check asks
            if self._fingerprint is None:
                self._fingerprint = self.model.fingerprint
            bounds = calibration_bounds(self.model.metadata, steps, self._fingerprint)
            if bounds is None:
                return None
            self._bounds[steps] = bounds
        if controls is None or not np.size(controls):
            return bounds.at(None)
        u = np.asarray(controls, dtype=float)
        rows = [bounds.at(float(v))
                for v in np.minimum.accumulate(u.reshape(-1, u.shape[-1])[:, 0])]
        if all(r is rows[0] for r in rows[1:]):
            return rows[0]
        return np.stack([rows[0][0]] + [r[1] for r in rows[1:]])

    def push(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray, steps: int) -> Push:
        if steps > self.horizon:
            raise ConfigError(f"{steps} steps exceed the network horizon of {self.horizon}")
        e, r = _network().predict_trajectories(self.model.net, e0, d, u_ref, steps,
                                                  self.config.dt)
        n, de = e0.shape
        es = np.empty((steps + 1, n, de), dtype=np.float32)  # float32: what the net computes
        es[0] = e0
        es[1:] = e.transpose(1, 0, 2)
        lr = np.zeros((steps + 1, n), dtype=np.float32)
        lr[1:] = r.T
        return Push(es, lr)

    def push_at(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray, at: np.ndarray
                ) -> np.ndarray:
        if at.max() > self.horizon:
            raise ConfigError(f"{at.max()} steps exceed the network horizon of {self.horizon}")
        return _network().predict_errors_at(self.model.net, e0, d, u_ref, at,
                                               self.config.dt).transpose(1, 0, 2)


class ClosedLoopBeyond:
    """A learned flow whose samples outside the region its error was calibrated on are
    followed on the robot's closed loop: a sample whose errors at a segment's start lie
    outside the default support (``truncation_sigma`` x the robot's default
    ``initial_std``, within the training box: where :mod:`.calibration` measured the
    network's error, so where its margin holds) is pushed through that segment by
    :class:`ExactFlow`, the rest by the network. No sample is left unknown (its mass
    bounded apart) or refused.

    For an initial support wider than the training box (a robot file's
    ``max_initial_std``, docs/robots.md); a check whose support fits uses the network
    alone. The name, horizon, margin and the domain of the controls and disturbances are
    the network's (a sample the closed loop follows needs no margin; it gets the
    network's, which only raises its bound)."""

    def __init__(self, network: NetworkFlow):
        self.network = network
        self.exact = ExactFlow(network.config)
        self.name = network.name
        self.config = cfg = network.config
        box = np.asarray(network.model.config["training"]["error_box"], dtype=float)
        self._calibrated = np.minimum(cfg.truncation_sigma * np.asarray(cfg.initial_std), box)

    @property
    def horizon(self) -> int:
        return self.network.horizon

    def margin(self, steps: int, controls: np.ndarray | None = None) -> np.ndarray | None:
        return self.network.margin(steps, controls)

    def domain_violation(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray
                         ) -> tuple[str, str] | None:
        """The network's, but for the errors: every error has a model."""
        return self.network.domain_violation(np.zeros((0, e0.shape[-1])), d, u_ref)

    def outside_errors(self, e: np.ndarray) -> np.ndarray:
        return np.zeros(e.shape[0], dtype=bool)

    def routed(self, e: np.ndarray) -> np.ndarray:
        """(n,) the samples the closed loop follows: errors outside the calibrated region."""
        return np.any(np.abs(e) > self._calibrated + NetworkFlow._TOL, axis=-1)

    def push(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray, steps: int) -> Push:
        out = self.routed(e0)
        if not out.any():
            return self.network.push(e0, d, u_ref, steps)
        es = np.empty((steps + 1,) + e0.shape, dtype=np.float32)
        lr = np.empty((steps + 1, e0.shape[0]), dtype=np.float32)
        for rows, flow in ((~out, self.network), (out, self.exact)):
            if rows.any():
                p = flow.push(e0[rows], d[rows], _rows_of(u_ref, rows), steps)
                es[:, rows], lr[:, rows] = p.e, p.log_ratio
        return Push(es, lr)

    def push_at(self, e0: np.ndarray, d: np.ndarray, u_ref: np.ndarray, at: np.ndarray
                ) -> np.ndarray:
        out = self.routed(e0)
        if not out.any():
            return self.network.push_at(e0, d, u_ref, at)
        es = np.empty((len(at),) + e0.shape, dtype=np.float32)
        for rows, flow in ((~out, self.network), (out, self.exact)):
            if rows.any():
                es[:, rows] = flow.push_at(e0[rows], d[rows], _rows_of(u_ref, rows), at)
        return es


def _rows_of(u_ref: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The reference controls of the samples ``rows``: one control shared by all, or theirs."""
    u = np.asarray(u_ref)
    return u if u.ndim == 1 else u[rows]


#: Flow models by name: the all-steps network (default, fast), the paper's network
#: with time as an input, and the exact closed loop.
FLOWS = names.FLOWS


def make_flow(kind: str, config: SystemConfig, checkpoint: str | Path | None = None) -> FlowModel:
    """A flow model by name (see :data:`FLOWS`); ``checkpoint`` overrides the shipped file."""
    if kind == "network":
        return NetworkFlow.from_checkpoint(config, checkpoint, arch="trajectory")
    if kind == "paper-network":
        return NetworkFlow.from_checkpoint(config, checkpoint, arch="time")
    if kind == "exact":
        return ExactFlow(config)
    raise ConfigError(f"unknown flow model {kind!r}; expected one of {FLOWS}")
