"""An identified closed loop: a unicycle whose tracking controller was learned from its runs.

The kinematics of a differential-drive robot are known (x' = v cos theta, y' = v sin theta,
theta' = omega); its tracking controller is not. The identification
(:mod:`density_planner_ros.analysis.identification`) fits the controller as a small MLP

    (v, omega) = (v_ref cos e_theta + dv(e, u_ref), omega_ref + domega(e, u_ref)) + d

of the Kanayama tracking error ``e`` and the reference control ``u_ref``, with ``d`` the
constant additive disturbance of the rest of the package. The closed-loop error dynamics
are then the unicycle's (docs/design.md, Kanayama convention)

    e_x' = omega e_y - v + v_ref cos e_theta,   e_y' = -omega e_x + v_ref sin e_theta,
    e_theta' = omega_ref - omega,

a vector field e' = g(e, d; u_ref) that is smooth (tanh units) and whose divergence

    div_e g = e_y domega/de_x - dv/de_x - e_x domega/de_y - domega/de_theta

is computed exactly from the MLP's Jacobian (forward-mode, in numpy), so Liouville's
equation holds exactly for the identified model. With the feedforward part alone
(dv = domega = 0) the loop has no feedback; the paper's Kanayama controller is
dv = k1 e_x, domega = v_ref (k2 e_y + k3 sin e_theta), which the MLP can represent.

**Look-ahead features.** A path follower steers towards the reference ahead of it. The
MLP reads, beside (e, u_ref), for each of a few look-ahead distances (m) and times (s,
times v_ref) the curvature of the arc that leaves the robot along its heading and passes
through the reference's point that far ahead on its constant-control arc, minus the
reference's own curvature (:func:`lookahead_curvatures`: zero at e = 0), and that curvature
times the feedforward speed. They are smooth in e (their Jacobian is exact too) and do not
name a controller: they only give the MLP the reference's geometry ahead in the robot's
frame, which a tracking controller's command depends on strongly and rationally (the
look-ahead point moves by a sizeable fraction of its distance within the initial spread),
where a small tanh MLP of the raw error fits the large-error transients poorly.

Why the structure and not a black-box e' = MLP(e, u_ref): the kinematics are physics, not
data; keeping them leaves the MLP only what is unknown (the controller, including the
average effect of actuator lag), makes the disturbance enter where the car's does (so the
flow networks, training boxes and estimators apply unchanged) and extrapolates the
geometry correctly outside the recorded errors.

This module holds the controller (:class:`ControllerWeights`, inference in numpy: the same
weights as the torch module of the fit) and its checkpoint; the closed loop is
:class:`~density_planner_ros.core.model.systems.IdentifiedSystem`, which
``TrackingSystem(config)`` builds for a robot file with ``controller: identified``. A
checkpoint is a dictionary of tensors and primitive values loaded with
``torch.load(weights_only=True)``.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from density_planner_ros.core.model.config import ConfigError, SystemConfig
import pickle

#: Format tag of an identified controller's checkpoint.
CONTROLLER_FORMAT = "density_planner_ros/identified-controller/1"


def reference_arc(u_ref: Any, lookahead: np.ndarray, xp: Any = np) -> tuple[Any, Any, Any]:
    """(kr, sx, sy): the curvature of the reference's constant-control arc (n, 1) and its
    points at the ``lookahead`` (J, 2) rows' distances ahead, (n, J) each, in the
    reference's frame, for reference controls u_ref (n, 2). They depend on u_ref only."""
    v, w = u_ref[..., :1], u_ref[..., 1:2]
    moving = v > 0
    kr = xp.where(moving, w / xp.where(moving, v, xp.ones_like(v)), xp.zeros_like(w))
    look = xp.asarray(lookahead[:, 0]) + v * xp.asarray(lookahead[:, 1])   # (n, J)
    half = 0.5 * kr * look                    # half the reference arc's angle
    sx = look * xp.sinc(2.0 * half / math.pi)          # the arc's point, reference frame
    sy = look * half * xp.sinc(half / math.pi) ** 2
    return kr, sx, sy


def lookahead_curvatures(e: Any, u_ref: Any, lookahead: np.ndarray, xp: Any = np,
                         jacobian: bool = False) -> tuple[Any, Any]:
    """(n, J) the look-ahead features' curvatures (module doc) at kinematic errors e (n, 3)
    and reference controls u_ref (n, 2), for ``lookahead`` (J, 2) rows (distance [m],
    time [s]): the look-ahead is distance + time * v_ref. ``xp``: numpy, or torch for the
    fit (the same arithmetic). With ``jacobian`` (numpy only) also their derivatives with
    respect to e, (n, J, 3)."""
    kr, sx, sy = reference_arc(u_ref, lookahead, xp)
    c, s = xp.cos(e[..., 2:3]), xp.sin(e[..., 2:3])
    px = e[..., :1] + c * sx - s * sy
    py = e[..., 1:2] + s * sx + c * sy
    r2 = px * px + py * py + 1e-12
    k = 2.0 * py / r2
    if not jacobian:
        return k - kr, None
    dk_dpx = -4.0 * px * py / r2 ** 2
    dk_dpy = 2.0 / r2 - 4.0 * py * py / r2 ** 2
    jac = np.stack([dk_dpx, dk_dpy, dk_dpx * (-s * sx - c * sy) + dk_dpy * (c * sx - s * sy)],
                   axis=-1)
    return k - kr, jac


def controller_inputs(e: Any, u_ref: Any, lookahead: np.ndarray, xp: Any = np,
                      jacobian: bool = False) -> tuple[Any, Any]:
    """The MLP's raw inputs (n, 5 + 2J): (e, u_ref), the look-ahead curvatures k_j and
    v_ref cos(e_theta) k_j (module doc); with ``jacobian`` (numpy only) their derivatives
    with respect to e (n, 5 + 2J, 3)."""
    k, dk = lookahead_curvatures(e, u_ref, lookahead, xp, jacobian)
    vff = u_ref[..., :1] * xp.cos(e[..., 2:3])
    x = xp.concatenate([e, u_ref, k, vff * k], -1)
    if not jacobian:
        return x, None
    n, J = e.shape[:-1], k.shape[-1]
    jac = np.zeros(n + (5 + 2 * J, 3))
    jac[..., 0, 0] = jac[..., 1, 1] = jac[..., 2, 2] = 1.0
    jac[..., 5:5 + J, :] = dk
    jac[..., 5 + J:, :] = vff[..., None] * dk
    jac[..., 5 + J:, 2] -= (u_ref[..., :1] * np.sin(e[..., 2:3])) * k
    return x, jac


def linear_features(e: Any, u_ref: Any, x: Any, xp: Any = np) -> Any:
    """The linear part's features (n, 9 + 3J) from the errors, the controls and the MLP's
    raw inputs x (:func:`controller_inputs`): (e, v_ref e, omega_ref e), then the look-ahead
    curvatures k_j, v_ref cos(e_theta) k_j and e_x k_j (a speed that follows e_x times a
    curvature: a path follower's turn rate, linear in them)."""
    k = x[..., 5:5 + (x.shape[-1] - 5) // 2]
    return xp.concatenate([e, u_ref[..., :1] * e, u_ref[..., 1:2] * e, x[..., 5:],
                           e[..., :1] * k], -1)


def linear_jacobian(e: np.ndarray, u_ref: np.ndarray, x: np.ndarray, dx: np.ndarray
                    ) -> np.ndarray:
    """d :func:`linear_features` / de (n, 9 + 3J, 3) from x and its Jacobian dx."""
    J = (x.shape[-1] - 5) // 2
    n = e.shape[:-1]
    out = np.zeros(n + (9 + 3 * J, 3))
    for i in range(3):
        out[..., i, i] = 1.0
        out[..., 3 + i, i] = u_ref[..., 0]
        out[..., 6 + i, i] = u_ref[..., 1]
    out[..., 9:9 + 2 * J, :] = dx[..., 5:, :]
    out[..., 9 + 2 * J:, :] = e[..., :1, None] * dx[..., 5:5 + J, :]
    out[..., 9 + 2 * J:, 0] += x[..., 5:5 + J]
    return out


@dataclass(frozen=True)
class ControllerWeights:
    """``(e, u_ref) -> (dv, domega)``: an MLP (tanh hidden layers, a linear output) plus a
    linear part ``linear @ (e, v_ref e, omega_ref e, look-ahead terms)``
    (:func:`linear_features`), which holds a linear feedback whose gains change with the
    reference control (Kanayama's is one) or a turn rate that follows a look-ahead
    curvature, and extrapolates it, leaving the MLP the nonlinear rest.

    Inputs are normalised as ``(x - in_mean) / in_std`` with x = (e_x, e_y, e_theta, v_ref,
    omega_ref) followed by the look-ahead features of the ``lookahead`` rows (none: the
    raw inputs only; :func:`controller_inputs`); outputs are multiplied by ``out_scale``."""

    weights: tuple[np.ndarray, ...]   #: (out, in) matrices, hidden layers then the output
    biases: tuple[np.ndarray, ...]
    in_mean: np.ndarray               #: (5 + 2J,)
    in_std: np.ndarray                #: (5 + 2J,)
    out_scale: np.ndarray             #: (2,)
    #: (2, 9 + 3J) the linear part: (dv, domega) += linear @ :func:`linear_features`
    #: (e, v_ref e, omega_ref e and the look-ahead terms)
    linear: np.ndarray = field(default_factory=lambda: np.zeros((2, 9)))
    #: (J, 2) the look-ahead features' (distance [m], time [s]) rows
    lookahead: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self) -> None:
        if len(self.weights) != len(self.biases) or len(self.weights) < 1:
            raise ConfigError("an identified controller needs matching weights and biases")
        inputs = 5 + 2 * len(self.lookahead)
        if self.lookahead.ndim != 2 or self.lookahead.shape[1] != 2:
            raise ConfigError(f"an identified controller's look-ahead rows are (J, 2), got "
                              f"{self.lookahead.shape}")
        if self.weights[0].shape[1] != inputs or self.weights[-1].shape[0] != 2:
            raise ConfigError(f"an identified controller maps {inputs} inputs to 2 outputs, "
                              f"got {self.weights[0].shape[1]} -> {self.weights[-1].shape[0]}")
        if self.in_mean.shape != (inputs,) or self.in_std.shape != (inputs,):
            raise ConfigError(f"an identified controller's input scales have {inputs} "
                              f"entries, got {self.in_mean.shape} and {self.in_std.shape}")
        if self.linear.shape != (2, 9 + 3 * len(self.lookahead)):
            raise ConfigError(f"an identified controller's linear part is (2, "
                              f"{9 + 3 * len(self.lookahead)}), got {self.linear.shape}")
        for a in (*self.weights, *self.biases, self.in_mean, self.in_std, self.out_scale,
                  self.linear, self.lookahead):
            if not np.all(np.isfinite(a)):
                raise ConfigError("an identified controller's weights must be finite")
        if np.any(self.in_std <= 0):
            raise ConfigError("an identified controller's input scales must be > 0")
        object.__setattr__(self, "_at_control", {})

    def at_control(self, u_ref: np.ndarray) -> "FixedControl":
        """The controller with its reference control fixed at ``u_ref`` (2,): what a
        segment's rollout evaluates at every step (:class:`FixedControl`; kept for the
        last few controls)."""
        u = np.asarray(u_ref, dtype=float).reshape(2)
        key = u.tobytes()
        cache = self._at_control
        fixed = cache.get(key)
        if fixed is None:
            if len(cache) >= 64:
                cache.clear()
            fixed = cache[key] = FixedControl(self, u)
        return fixed

    def correction(self, e: np.ndarray, u_ref: np.ndarray, jacobian: bool = False
                   ) -> tuple[np.ndarray, np.ndarray | None]:
        """(dv, domega) at errors ``e`` (n, 3) and controls ``u_ref`` (n, 2), and with
        ``jacobian`` their derivatives with respect to e: (n, 2, 3) (forward mode)."""
        x, dx = controller_inputs(e, u_ref, self.lookahead, jacobian=jacobian)
        h = (x - self.in_mean) / self.in_std
        tangent = None
        if jacobian:   # dh/de: (n, 3, width)
            tangent = np.swapaxes(dx, -1, -2) / self.in_std
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            z = h @ w.T + b
            if tangent is not None:
                tangent = tangent @ w.T
            if k < last:
                h = np.tanh(z)
                if tangent is not None:
                    tangent = tangent * (1.0 - h * h)[..., None, :]
            else:
                h = z
        out = h * self.out_scale + linear_features(e, u_ref, x) @ self.linear.T
        if tangent is None:
            return out, None
        jac = np.swapaxes(tangent * self.out_scale, -1, -2)
        return out, jac + self.linear @ linear_jacobian(e, u_ref, x, dx)

    def to_tensors(self) -> dict[str, Any]:
        """Plain tensors for a checkpoint (torch: the optional dependency of the fit)."""
        import torch  # heavy optional dependency: only checkpoint I/O needs it
        out: dict[str, Any] = {"in_mean": torch.tensor(self.in_mean),
                               "in_std": torch.tensor(self.in_std),
                               "out_scale": torch.tensor(self.out_scale),
                               "linear": torch.tensor(self.linear),
                               "lookahead": torch.tensor(self.lookahead)}
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            out[f"weight{k}"] = torch.tensor(w)
            out[f"bias{k}"] = torch.tensor(b)
        return out

    @classmethod
    def from_tensors(cls, data: Mapping[str, Any]) -> "ControllerWeights":
        layers = sum(1 for k in data if k.startswith("weight"))
        try:
            return cls(tuple(np.asarray(data[f"weight{k}"], dtype=float) for k in range(layers)),
                       tuple(np.asarray(data[f"bias{k}"], dtype=float) for k in range(layers)),
                       np.asarray(data["in_mean"], dtype=float),
                       np.asarray(data["in_std"], dtype=float),
                       np.asarray(data["out_scale"], dtype=float),
                       np.asarray(data["linear"], dtype=float),
                       np.asarray(data.get("lookahead", np.zeros((0, 2))), dtype=float))
        except KeyError as exc:
            raise ConfigError(f"identified controller checkpoint lacks {exc.args[0]!r}") from None


class FixedControl:
    """:meth:`ControllerWeights.correction` at one reference control, without the Jacobian.

    A rollout of a segment evaluates the controller at every step with the same u_ref, so
    what depends on u_ref alone is done once here: the reference arc's look-ahead points,
    the input normalisation and the u_ref columns of the first layer, the linear part's
    u_ref-dependent gains and the output scale, all folded into two matrices over the
    features (e, k, cos(e_theta) k, e_x k). The same function as :meth:`correction`, to
    rounding (a step of a rollout of 256 samples costs about a fifth)."""

    def __init__(self, weights: ControllerWeights, u_ref: np.ndarray):
        v, w = float(u_ref[0]), float(u_ref[1])
        J = len(weights.lookahead)
        kr, sx, sy = reference_arc(np.asarray(u_ref, dtype=float)[None], weights.lookahead)
        self.kr = float(kr[0, 0])
        self.arc = sx[0] + 1j * sy[0]           # the arc's points as complex numbers
        w0, std, mean = weights.weights[0], weights.in_std, weights.in_mean
        scaled = w0 / std                       # (H, 5 + 2J): the normalisation folded in
        x_u = np.array([v, w])
        bias = weights.biases[0] - scaled @ mean + scaled[:, 3:5] @ x_u
        # first layer over (e, k, cos(e_theta) k, e_x k): the inputs v_ref cos(e_theta) k
        # are v times the third block; the fourth block feeds the linear part only
        first = np.zeros((3 + 3 * J, w0.shape[0]))
        first[:3] = scaled[:, :3].T
        first[3:3 + J] = scaled[:, 5:5 + J].T
        first[3 + J:3 + 2 * J] = v * scaled[:, 5 + J:].T
        lin = weights.linear
        linear = np.zeros((3 + 3 * J, 2))
        linear[:3] = (lin[:, 0:3] + v * lin[:, 3:6] + w * lin[:, 6:9]).T
        linear[3:3 + J] = lin[:, 9:9 + J].T
        linear[3 + J:3 + 2 * J] = v * lin[:, 9 + J:9 + 2 * J].T
        linear[3 + 2 * J:] = lin[:, 9 + 2 * J:].T
        self.linear = linear
        scale = weights.out_scale
        if len(weights.weights) == 1:         # no hidden layer: the first is the output
            first, bias = first * scale, bias * scale
        self.first, self.bias = first, bias
        self.hidden = [(np.ascontiguousarray(w.T), b)
                       for w, b in zip(weights.weights[1:-1], weights.biases[1:-1])]
        self.out = ((np.ascontiguousarray(weights.weights[-1].T) * scale,
                     weights.biases[-1] * scale)
                    if len(weights.weights) > 1 else None)

    def correction(self, e: np.ndarray) -> np.ndarray:
        """(dv, domega) at kinematic errors ``e`` (n, 3)."""
        theta = e[:, 2:3]
        c = np.cos(theta)
        # the look-ahead points in the robot's frame, as complex numbers: the error plus
        # the reference arc's points rotated by the heading error
        p = (e[:, :1] + 1j * e[:, 1:2]) + np.exp(1j * theta) * self.arc
        k = 2.0 * p.imag / (p.real * p.real + p.imag * p.imag + 1e-12) - self.kr
        feats = np.concatenate([e, k, c * k, e[:, :1] * k], axis=1)
        z = feats @ self.first + self.bias
        if self.out is None:
            return z + feats @ self.linear
        h = np.tanh(z)
        for w, b in self.hidden:
            h = np.tanh(h @ w + b)
        return h @ self.out[0] + self.out[1] + feats @ self.linear


def save_controller(path: str | Path, weights: ControllerWeights,
                    metadata: Mapping[str, Any]) -> str:
    """Write the controller checkpoint; returns its sha256 (recorded in the robot file)."""
    import torch  # heavy optional dependency: only checkpoint I/O needs it
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": CONTROLLER_FORMAT, "tensors": weights.to_tensors(),
                "metadata": dict(metadata)}, path)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_controller(path: str | Path, sha256: str | None = None
                    ) -> tuple[ControllerWeights, dict[str, Any]]:
    """Read a controller checkpoint (never running code from it); with ``sha256`` the file
    must be the one the robot file names."""

    import torch  # heavy optional dependency: only checkpoint I/O needs it
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"identified controller checkpoint {path} does not exist")
    raw = path.read_bytes()
    if sha256 is not None and hashlib.sha256(raw).hexdigest() != sha256:
        raise ConfigError(f"identified controller checkpoint {path} is not the one the robot "
                          f"file names (sha256 differs)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError) as exc:
        raise ConfigError(f"{path} is not a loadable checkpoint: "
                          f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                          ) from None
    if not isinstance(data, Mapping) or data.get("format") != CONTROLLER_FORMAT:
        raise ConfigError(f"{path} is not an identified controller checkpoint "
                          f"({CONTROLLER_FORMAT})")
    tensors = {k: v.numpy() for k, v in data["tensors"].items()}
    return ControllerWeights.from_tensors(tensors), dict(data.get("metadata", {}))


@lru_cache(maxsize=16)
def _cached(path: str, sha256: str, stat: tuple[int, int]) -> ControllerWeights:
    """One read per file version (``stat``: its size and mtime, so a changed file is read,
    and checked, again)."""
    return load_controller(path, sha256)[0]


def robot_controller(config: SystemConfig) -> ControllerWeights:
    """The identified controller a robot file names (resolved beside the file; read once
    per process for a path and sha256: every closed loop of the robot is built from it)."""
    if config.identified is None:
        raise ConfigError(f"robot {config.system} has no identified controller")
    base = Path(config.base_dir) if config.base_dir is not None else Path(".")
    path = base / config.identified["checkpoint"]
    try:
        st = path.stat()
    except OSError:
        raise ConfigError(f"identified controller checkpoint {path} does not exist") from None
    return _cached(str(path), config.identified["sha256"], (st.st_size, st.st_mtime_ns))


def identification_margin(config: SystemConfig, steps: int) -> np.ndarray | None:
    """(2, steps) bound [m] on the identified model's own position error at steps 1..steps
    of a plan's first segment (row 0) and of its later segments (row 1, steps H+1.. of a
    rollout): the conformal quantile of the held-out recorded runs' per-step residual the
    robot file stores (``identified.residual_bound``, measured over two horizons). Zeros for
    a robot that was not identified; None when the stored record is missing or too short
    for ``steps`` (no bound can be given, so a check needing one is refused, not passed)."""
    if config.controller != "identified" or config.identified is None:
        return np.zeros((2, steps))
    raw = config.identified.get("residual_bound")
    if raw is None:
        return None
    try:
        r = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        return None
    H = int(config.horizon)
    if r.ndim != 1 or len(r) < H + steps or not np.all(np.isfinite(r)) or np.any(r < 0):
        return None
    return np.stack([r[:steps], r[H:H + steps]])
