"""The learned flow map and density ratio, and its checkpoint format.

Two architectures share one checkpoint format:

* ``time`` -- the network of the paper: fully connected ReLU, 3 hidden layers of 128
  units, input (e0, d, u_ref, t), output (e_t, log rho_t - log rho_0). Pushing n
  samples through T steps costs n*T rows.
* ``trajectory`` -- the same MLP body with input (e0, d, u_ref) and all T steps of
  (e_t, log ratio) as output: one row per sample, about 20x cheaper per segment,
  which is what online checking needs (tens of milliseconds per check).

Inputs are normalised with the training boxes. Outputs are built so that t = 0 gives
exactly (e0, 0): ``e_t = e0 + tau * scale_e * g``, ``log ratio = tau * scale_r * h``
with tau = t / T, which puts the initial condition in the architecture instead of
asking the optimiser to learn it.

A checkpoint is a plain dictionary of tensors and primitive values, loaded with
``torch.load(weights_only=True)``: a file carrying a pickled object is refused, never run.
"""
from __future__ import annotations

import functools
import hashlib
import json
import pickle
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch
from torch import nn

from density_planner_ros.core.model import names
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.resources import share_path

CHECKPOINT_FORMAT = "density_planner_ros/flow-density/1"


class CheckpointError(ConfigError, RuntimeError):
    """A checkpoint is missing, damaged, unsafe or made for another system.

    A :class:`ConfigError`: a node given such a checkpoint exits with this one-line reason
    (``run_node``, exit code 2) instead of a traceback, before it advertises anything.
    """


ARCHITECTURES = names.ARCHITECTURES
#: Optional skip paths beside the MLP body: ``bilinear`` adds a linear map of the products
#: of (e0, d) with a quadratic polynomial in u_ref to the raw outputs (all-steps networks).
#: The closed loop is nearly linear in (e0, d) for a fixed control, with coefficients that
#: depend smoothly on the control; a ReLU body approximates such a map only piecewise, the
#: skip carries it exactly and leaves the body the nonlinear rest.
SKIPS = ("none", "bilinear")


class DensityNet(nn.Module):
    """MLP (e0, d, u_ref[, t]) -> (e_t, log-density ratio) for one step or all steps."""

    def __init__(self, error_dim: int, disturbance_dim: int, control_dim: int,
                 hidden: int = 128, layers: int = 3, arch: str = "time", horizon: int = 50,
                 skip: str = "none"):
        super().__init__()
        if arch not in ARCHITECTURES:
            raise ValueError(f"unknown architecture {arch!r}")
        if skip not in SKIPS or (skip != "none" and arch != "trajectory"):
            raise ValueError(f"skip {skip!r} is not available for the {arch} architecture")
        self.skip = skip
        self.error_dim, self.disturbance_dim, self.control_dim = error_dim, disturbance_dim, control_dim
        self.hidden, self.layers, self.arch, self.horizon = hidden, layers, arch, horizon
        in_dim = error_dim + disturbance_dim + control_dim + (1 if arch == "time" else 0)
        out_dim = (error_dim + 1) * (1 if arch == "time" else horizon)
        mods: list[nn.Module] = []
        width = in_dim
        for _ in range(layers):
            mods += [nn.Linear(width, hidden), nn.ReLU(inplace=True)]
            width = hidden
        mods.append(nn.Linear(width, out_dim))
        self.mlp = nn.Sequential(*mods)
        if skip == "bilinear":
            m, nz = control_dim, error_dim + disturbance_dim
            n_poly = 1 + m + m * (m + 1) // 2
            self.skip_linear = nn.Linear(n_poly * nz, out_dim, bias=False)
            nn.init.zeros_(self.skip_linear.weight)
        self.register_buffer("in_mean", torch.zeros(in_dim))
        self.register_buffer("in_std", torch.ones(in_dim))
        self.register_buffer("out_scale", torch.ones(error_dim + 1))
        self.register_buffer("t_max", torch.ones(()))

    def set_normalisation(self, in_mean: torch.Tensor, in_std: torch.Tensor,
                          out_scale: torch.Tensor, t_max: float) -> None:
        self.in_mean.copy_(in_mean)
        self.in_std.copy_(in_std)
        self.out_scale.copy_(out_scale)
        self.t_max.fill_(t_max)

    def _skip_features(self, xn: torch.Tensor) -> torch.Tensor:
        """(e0, d) (normalised) times [1, u, u_i u_j (i <= j)] (normalised u)."""
        nz = self.error_dim + self.disturbance_dim
        z, c = xn[:, :nz], xn[:, nz:nz + self.control_dim]
        iu, ju = self._pairs_upper()
        poly = torch.cat([torch.ones_like(c[:, :1]), c, c[:, iu] * c[:, ju]], dim=1)
        return (poly[:, :, None] * z[:, None, :]).reshape(xn.shape[0], -1)

    def _pairs_upper(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Index pairs i <= j of the controls (a constant of the architecture, made once)."""
        pairs = self.__dict__.get("_triu")
        if pairs is None:
            iu, ju = torch.triu_indices(self.control_dim, self.control_dim)
            pairs = self.__dict__["_triu"] = (iu, ju)
        return pairs

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``time``: rows (e0, d, u, t) -> (n, de+1); ``trajectory``: rows (e0, d, u) ->
        (n, horizon, de+1), step k+1 at index k."""
        xn = (x - self.in_mean) / self.in_std
        raw = self.mlp(xn)
        if self.skip == "bilinear":
            raw = raw + self.skip_linear(self._skip_features(xn))
        de = self.error_dim
        if self.arch == "time":
            y = raw * ((x[:, -1:] / self.t_max) * self.out_scale)
            y[:, :de] += x[:, :de]
            return y
        tau = torch.arange(1, self.horizon + 1, dtype=x.dtype)[None, :, None] / self.horizon
        y = raw.view(x.shape[0], self.horizon, de + 1) * (tau * self.out_scale)
        y[..., :de] += x[:, None, :de]
        return y

    def state_key(self) -> tuple:
        """Identity of the weights and normalisation as they are now: each tensor's id and
        version counter (which every in-place update -- an optimiser step,
        ``load_state_dict`` -- bumps, and an assignment replaces), for caches of what the
        network computes (:meth:`_derived`, the estimators' look-ahead)."""
        # the modules' own tables, not attribute access through nn.Module.__getattr__
        # (a check asks for this once per push: a tenth of a small push's time)
        tensors = [t for layer in self.mlp._modules.values() if isinstance(layer, nn.Linear)
                   for t in (layer._parameters["weight"], layer._parameters["bias"])]
        if self.skip == "bilinear":
            tensors.append(self._modules["skip_linear"]._parameters["weight"])
        buffers = self._buffers
        tensors += [buffers["in_mean"], buffers["in_std"], buffers["out_scale"]]
        return tuple((id(t), t._version) for t in tensors)

    def _derived(self) -> dict[str, Any]:
        """Tensors derived from the weights for :meth:`errors_at`: the body's weights and,
        per requested step set, the output rows. Kept in eval mode while no
        weight or buffer changes: the key is their ids (a tensor replaced by assignment)
        and version counters (which every in-place update -- an optimiser step,
        ``load_state_dict`` -- bumps). A check asks for the same few step sets many times;
        rebuilding them per call cost a third of a small batch's push."""
        key = self.state_key()
        cache = self.__dict__.get("_derived_cache")
        if self.training or cache is None or cache["key"] != key:
            body = [(layer.weight, layer.bias) for layer in self.mlp[:-1]
                    if isinstance(layer, nn.Linear)]
            cache = {"key": key, "body": body, "rows": {}}
            if not self.training:
                self.__dict__["_derived_cache"] = cache
        return cache

    def _output_rows(self, at: torch.Tensor, derived: dict[str, Any]):
        """(output weights (R, hidden), bias (R,), skip weights^T or None, scale) of the
        errors at steps ``at`` (1-based), R = S * de rows, the weights and bias padded with
        zero rows to a multiple of ``FUSED_PAD`` (the fused path's fixed shapes)."""
        key = tuple(at.tolist())
        rows_cache = derived["rows"]
        if key not in rows_cache:
            de = self.error_dim
            rows = ((at[:, None] - 1) * (de + 1) + torch.arange(de)).reshape(-1)
            out = self.mlp[-1]
            scale = (at.to(out.weight.dtype)[:, None] / self.horizon) * self.out_scale[:de]
            pad = -rows.numel() % self.FUSED_PAD
            entry = (torch.nn.functional.pad(out.weight[rows], (0, 0, 0, pad)),
                     torch.nn.functional.pad(out.bias[rows], (0, pad)),
                     self.skip_linear.weight[rows].t() if self.skip == "bilinear" else None,
                     scale)
            if self.training:
                return entry
            if len(rows_cache) > 256:
                rows_cache.clear()
            rows_cache[key] = entry
        return rows_cache[key]

    def train(self, mode: bool = True) -> "DensityNet":
        self.__dict__.pop("_derived_cache", None)
        return super().train(mode)

    #: rows per block of the fused path, and the multiple its shapes are padded to
    FUSED_BLOCK, FUSED_PAD = 512, 32

    def _fused_raw(self, fused: Callable[..., torch.Tensor], xn: torch.Tensor,
                   body: list[tuple[torch.Tensor, torch.Tensor]], w: torch.Tensor,
                   b: torch.Tensor, R: int) -> torch.Tensor:
        """(R, n) raw outputs of the normalised rows ``xn`` on the fused path, block by
        block (:meth:`errors_at`)."""
        n = xn.shape[0]
        raw = torch.empty((R, n), dtype=xn.dtype)
        for s in range(0, n, self.FUSED_BLOCK):
            hidden = xn[s:s + self.FUSED_BLOCK]
            m = hidden.shape[0]
            hidden = torch.nn.functional.pad(hidden, (0, 0, 0, -m % self.FUSED_PAD))
            for w_l, b_l in body:
                hidden = fused(hidden, w_l, b_l, "relu", [], "")
            raw[:, s:s + m] = fused(hidden, w, b, "none", [], "")[:m, :R].t()
        return raw

    def warm_fused(self) -> None:
        """Make the fused path's kernels for every block size and output width it can meet
        (:meth:`errors_at`), so that no estimate pays for building one; nothing without
        oneDNN or for the per-step architecture."""
        fused = _fused_linear()
        body = self._derived()["body"]
        shapes = (tuple(w.shape for w, _ in body), self.horizon * self.error_dim)
        if fused is None or self.arch != "trajectory" or shapes in _WARM:
            return
        _WARM.add(shapes)         # the kernels are the process's, for any weights
        widths = range(self.FUSED_PAD, self.horizon * self.error_dim + self.FUSED_PAD,
                       self.FUSED_PAD)
        with torch.inference_mode():
            for m in range(self.FUSED_PAD, self.FUSED_BLOCK + 1, self.FUSED_PAD):
                hidden = torch.zeros((m, body[0][0].shape[1]))
                for w_l, b_l in body:
                    hidden = fused(hidden, w_l, b_l, "relu", [], "")
                for r in widths:
                    fused(hidden, torch.zeros((r, self.hidden)), torch.zeros(r), "none", [], "")

    def errors_at(self, x: torch.Tensor, at: torch.Tensor) -> torch.Tensor:
        """``trajectory`` only: rows (e0, d, u) -> errors at steps ``at`` (1-based), without
        the log ratios, component-major: (len(at), de, n).

        Only the output rows of those steps are computed: where a caller needs a few steps
        of a segment (the ones that can reach an obstacle, and the end for chaining) this
        skips most of the output layer and all of the reshaping of the full forward pass.
        The output layer is computed transposed, so each error coordinate of a step is
        contiguous over the samples: the positions and distances computed from it next
        run on contiguous rows (a sample-major layout cost the hovercraft's 512,000-sample
        check a tenth of its time in strided reads).

        Without autograd, in float32 (an estimate), the products run on oneDNN's fused linear
        (:func:`_fused_linear`) where torch has it: on this project's AVX-512 machine 2-2.5x
        faster than MKL's sgemm for these shapes, which dispatches a slower kernel on AMD
        CPUs; the outputs differ from the addmm path's in the last bits of float32 (a
        different summation order), far inside the calibrated model margin. oneDNN builds
        a kernel per shape (about a millisecond each, cached for the process), so the rows
        go in blocks of ``FUSED_BLOCK`` and every product's dimensions are padded to
        multiples of ``FUSED_PAD``: a few dozen shapes, all made by :meth:`warm_fused`.
        """
        if self.arch != "trajectory":
            raise ValueError("errors_at needs the all-steps architecture")
        de = self.error_dim
        derived = self._derived()
        xn = (x - self.in_mean) / self.in_std
        w, b, skip_t, scale = self._output_rows(at, derived)
        R = at.numel() * de
        fused = (_fused_linear() if not torch.is_grad_enabled() and x.dtype == torch.float32
                 else None)
        if fused is not None:
            raw = self._fused_raw(fused, xn, derived["body"], w, b, R)
        else:
            hidden = xn
            for w_l, b_l in derived["body"]:       # the body's Linear + ReLU
                hidden = torch.addmm(b_l, hidden, w_l.t()).relu_()
            raw = torch.addmm(b[:R, None], w[:R], hidden.t())               # (R, n)
        if skip_t is not None:
            raw += skip_t.t() @ self._skip_features(xn).t()
        return raw.view(at.numel(), de, x.shape[0]).mul_(scale[:, :, None]).add_(
            x[:, :de].t()[None])


def fused_linear_available() -> bool:
    """Whether :meth:`DensityNet.errors_at` runs on oneDNN's fused linear (without autograd)."""
    return _fused_linear() is not None


#: the layer shapes :meth:`DensityNet.warm_fused` has made the kernels for in this process
_WARM: set[tuple] = set()


@functools.cache
def _fused_linear() -> Callable[..., torch.Tensor] | None:
    """torch's oneDNN linear with a fused activation (x, weight, bias, "relu" or "none",
    [], "") -> x @ weight^T + bias, or None where this torch build has no oneDNN. The op is
    torch's own (inductor's CPU lowering of Linear)."""
    if not torch.backends.mkldnn.is_available():
        return None
    try:
        return torch.ops.mkldnn._linear_pointwise
    except (AttributeError, RuntimeError):
        return None


@dataclass
class LoadedModel:
    """A network with the metadata of its checkpoint.

    ``provenance``: ``shipped`` (a file of the package's models/ directory whose sha256
    matches models/manifest.json), ``foreign`` (any other file) or ``memory`` (not loaded
    from a file)."""

    net: DensityNet
    system: str
    config: dict[str, Any]
    metadata: dict[str, Any]
    path: Path | None
    sha256: str
    provenance: str = "memory"

    @property
    def horizon(self) -> int:
        return int(self.config["horizon"])

    @property
    def fingerprint(self) -> str:
        return model_fingerprint(self.net, self.config)


def model_fingerprint(net: DensityNet, config: Mapping[str, Any]) -> str:
    """sha256 of what a calibration is valid for: the weights, the normalisation and the
    config the network was trained with (its training box, dt, gains, control limits).
    A calibration record carries it; a checkpoint re-saved with another box, other weights
    or another config no longer matches, and its calibration is not used."""
    h = hashlib.sha256()
    for name, tensor in sorted(net.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    keys = ("system", "dt", "horizon", "gains", "control_low", "control_high", "training")
    h.update(json.dumps({k: config.get(k) for k in keys}, sort_keys=True).encode())
    h.update(json.dumps([net.error_dim, net.disturbance_dim, net.control_dim, net.hidden,
                         net.layers, net.arch, net.horizon, net.skip]).encode())
    return h.hexdigest()


#: The shipped checkpoints' identities: models/manifest.json.
MANIFEST = "manifest.json"


def shipped_models_dir() -> Path:
    return share_path("models")


def read_manifest(models_dir: Path | None = None) -> dict[str, Any]:
    """The manifest of a models directory ({} when there is none or it is unreadable)."""
    path = (models_dir or shipped_models_dir()) / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def write_manifest(models_dir: Path | None = None) -> Path:
    """Record sha256, system, architecture, training box and calibration bound of every
    checkpoint in ``models_dir`` (run by ``train`` and ``calibrate`` when they write there)."""
    models_dir = models_dir or shipped_models_dir()
    entries = {}
    for file in sorted(models_dir.glob("*.pt")):
        model = load_checkpoint(file, check_manifest=False)
        cal = model.metadata.get("calibration") or {}
        entries[file.name] = {
            "sha256": model.sha256, "system": model.system, "arch": model.net.arch,
            "training": model.config.get("training"), "fingerprint": model.fingerprint,
            "calibration_max_bound_m": cal.get("max_bound")}
    path = models_dir / MANIFEST
    path.write_text(json.dumps(entries, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return path


def save_checkpoint(path: str | Path, net: DensityNet, config: SystemConfig | Mapping[str, Any],
                    metadata: Mapping[str, Any]) -> Path:
    """Write weights, normalisation, dimensions, system, config and metrics.

    ``config`` is a SystemConfig or the plain-data config of an existing checkpoint (a
    re-saved checkpoint keeps the config it was trained with)."""
    path = Path(path)
    cfg = config.to_dict() if isinstance(config, SystemConfig) else dict(config)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    payload = {
        "format": CHECKPOINT_FORMAT,
        "system": cfg["system"],
        "dims": {"error": net.error_dim, "disturbance": net.disturbance_dim,
                 "control": net.control_dim, "hidden": net.hidden, "layers": net.layers,
                 "arch": net.arch, "horizon": net.horizon, "skip": net.skip},
        "config": cfg,
        "metadata": dict(metadata),
        "state_dict": state,
    }
    torch.save(payload, path)
    return path


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _one_line(exc: BaseException, limit: int = 300) -> str:
    """An exception's text on one line (torch's are multi-line and carry ANSI codes)."""
    text = " ".join(re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).split()) or type(exc).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _provenance(path: Path, sha: str, check_manifest: bool) -> str:
    """``shipped`` for a checkpoint listed in the manifest.json beside it and in the
    package's models/ directory, else ``foreign``; CheckpointError if it is listed with
    another sha256 (modified or replaced)."""
    provenance = "foreign"
    entry = read_manifest(path.parent).get(path.name) if check_manifest else None
    if isinstance(entry, dict):
        if entry.get("sha256") != sha:
            raise CheckpointError(
                f"checkpoint {path} does not match the {MANIFEST} beside it (sha256 "
                f"{sha[:12]}, listed {str(entry.get('sha256'))[:12]}): it was modified or "
                f"replaced; restore it or re-run density-planner train / calibrate")
        try:
            if path.resolve().parent == shipped_models_dir().resolve():
                provenance = "shipped"
        except FileNotFoundError:
            pass
    return provenance


def _read_payload(path: Path) -> dict[str, Any]:
    """The checkpoint's payload, tensors and plain data only; CheckpointError for a
    damaged file, pickled objects or another format."""
    # torch.save writes a zip archive with a CRC-32 per record: a cut, corrupted or edited
    # file is refused here, before torch reads any of it
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path} is damaged or not a checkpoint: "
                              f"{_one_line(exc)}") from exc
    if bad is not None:
        raise CheckpointError(f"checkpoint {path} is damaged or was modified: the CRC-32 of "
                              f"record {bad} does not match its contents")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"refusing checkpoint {path}: it holds pickled objects beyond tensors and plain "
            f"data (a file that could run code is never loaded): {_one_line(exc)}"
        ) from exc
    except Exception as exc:  # truncated zip, not a torch file, ...
        raise CheckpointError(f"checkpoint {path} is damaged or not a checkpoint: "
                              f"{_one_line(exc)}") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a {CHECKPOINT_FORMAT} file")
    return payload


def load_checkpoint(path: str | Path, config: SystemConfig | None = None,
                    system: str | None = None, *, check_manifest: bool = True) -> LoadedModel:
    """Load and check a checkpoint; raise :class:`CheckpointError` with a clear reason.

    ``system``/``config`` state what the caller expects; a checkpoint for another system
    or with other dimensions is refused. A file listed in the manifest.json beside it must
    have the sha256 recorded there (a shipped checkpoint that was edited, re-saved or
    replaced is refused). Provenance ``shipped``: listed, matching, and in the package's
    models/ directory; anything else loads as ``foreign``.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    sha = _file_sha256(path)
    provenance = _provenance(path, sha, check_manifest)
    payload = _read_payload(path)
    want = system or (config.system if config is not None else None)
    got = payload.get("system")
    if want is not None and got != want:
        raise CheckpointError(
            f"checkpoint {path} was trained for system {got!r}, not {want!r}")
    try:
        dims = payload["dims"]
        net = DensityNet(int(dims["error"]), int(dims["disturbance"]), int(dims["control"]),
                         int(dims["hidden"]), int(dims["layers"]), str(dims.get("arch", "time")),
                         int(dims.get("horizon", payload["config"]["horizon"])),
                         str(dims.get("skip", "none")))
        if config is not None and (net.error_dim, net.disturbance_dim, net.control_dim) != (
                config.error_dim, config.disturbance_dim, config.control_dim):
            raise CheckpointError(
                f"checkpoint {path} has dimensions (error, disturbance, control) = "
                f"{(net.error_dim, net.disturbance_dim, net.control_dim)}, the {config.system} "
                f"config needs {(config.error_dim, config.disturbance_dim, config.control_dim)}")
        net.load_state_dict(payload["state_dict"], strict=True)
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"checkpoint {path} has missing or mismatched weights: "
                              f"{_one_line(exc)}") from exc
    for name, tensor in net.state_dict().items():
        if not torch.all(torch.isfinite(tensor)):
            raise CheckpointError(f"checkpoint {path} has non-finite values in {name}")
    if config is not None and abs(float(payload["config"]["dt"]) - config.dt) > 1e-12:
        raise CheckpointError(f"checkpoint {path} was trained with dt={payload['config']['dt']}, "
                              f"config has dt={config.dt}")
    net.eval()
    return LoadedModel(net, got, dict(payload["config"]), dict(payload.get("metadata", {})),
                       path, sha, provenance)


def predict_trajectories(net: DensityNet, e0: np.ndarray, d: np.ndarray, u: np.ndarray,
                         steps: int, dt: float, batch: int = 65536
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Errors (n, steps, de) and log ratios (n, steps) at steps 1..steps (float32, no grad).

    ``u`` is (m,) for one control shared by all samples or (n, m).
    """
    n, de = e0.shape
    base = _input_rows(net, e0, d, u)
    with torch.inference_mode():
        if net.arch == "trajectory":
            if steps > net.horizon:
                raise ValueError(f"{steps} steps exceed the network horizon {net.horizon}")
            out = np.empty((n, steps, de + 1), dtype=np.float32)
            for s in range(0, n, batch):
                out[s:s + batch] = net(torch.from_numpy(base[s:s + batch])).numpy()[:, :steps]
        else:
            x = np.empty((n, steps, base.shape[1] + 1), dtype=np.float32)
            x[..., :-1] = base[:, None]
            x[..., -1] = np.arange(1, steps + 1) * dt
            rows = x.reshape(-1, x.shape[-1])
            flat = np.empty((rows.shape[0], de + 1), dtype=np.float32)
            for s in range(0, rows.shape[0], batch):
                flat[s:s + batch] = net(torch.from_numpy(rows[s:s + batch])).numpy()
            out = flat.reshape(n, steps, de + 1)
    return out[..., :de], out[..., de]


def _input_rows(net: DensityNet, e0: np.ndarray, d: np.ndarray, u: np.ndarray
                ) -> np.ndarray:
    """The network's input rows (e0, d, u) (n, de + dd + m), written straight into float32
    (one pass, the same rounding as converting their concatenation); ``u`` (m,) or (n, m)."""
    n, de = e0.shape
    base = np.empty((n, de + d.shape[1] + net.control_dim), dtype=np.float32)
    base[:, :de], base[:, de:de + d.shape[1]], base[:, de + d.shape[1]:] = e0, d, u
    return base


def predict_errors_at(net: DensityNet, e0: np.ndarray, d: np.ndarray, u: np.ndarray,
                      at: np.ndarray, dt: float, batch: int = 2048) -> np.ndarray:
    """Errors (n, len(at), de) at the 1-based steps ``at`` only (float32, no grad)."""
    n, de = e0.shape
    if at.size and (at.min() < 1 or at.max() > net.horizon):
        raise ValueError(f"steps {at.min()}..{at.max()} outside 1..{net.horizon}")
    base = _input_rows(net, e0, d, u)
    with torch.inference_mode():
        if net.arch == "trajectory":      # component-major in memory (DensityNet.errors_at)
            steps = torch.from_numpy(np.asarray(at, dtype=np.int64))
            if n <= batch:                # one batch: the network's own array, no copy
                return net.errors_at(torch.from_numpy(base), steps).numpy().transpose(2, 0, 1)
            major = np.empty((at.size, de, n), dtype=np.float32)
            for s in range(0, n, batch):
                major[:, :, s:s + batch] = net.errors_at(torch.from_numpy(base[s:s + batch]),
                                                         steps).numpy()
            return major.transpose(2, 0, 1)
        # the (e0, d, u, t) network: one row per sample and requested time
        out = np.empty((n, at.size, de), dtype=np.float32)
        x = np.empty((n, at.size, base.shape[1] + 1), dtype=np.float32)
        x[..., :-1] = base[:, None]
        x[..., -1] = np.asarray(at) * dt
        rows = x.reshape(-1, x.shape[-1])
        flat = out.reshape(-1, de)
        for s in range(0, rows.shape[0], batch):
            flat[s:s + batch] = net(torch.from_numpy(rows[s:s + batch])).numpy()[:, :de]
    return out

