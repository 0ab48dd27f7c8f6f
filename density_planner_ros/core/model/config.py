"""Typed, validated system configuration loaded from ``config/<system>.yaml``.

One :class:`SystemConfig` object is shared by the dynamics, the data generator,
the network, the estimators, the planner and the nodes, so every part agrees on
gains, limits and the default uncertainty.
"""
from __future__ import annotations

import math
import reprlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from density_planner_ros.resources import share_path

SYSTEMS = ("car", "hovercraft")

#: Names of the coordinates per system, in the order used everywhere.
STATE_NAMES = {"car": ("x", "y", "theta"), "hovercraft": ("x", "y", "z", "theta")}
ERROR_NAMES = {"car": ("e_x", "e_y", "e_theta"), "hovercraft": ("e_x", "e_y", "e_z", "e_theta")}
CONTROL_NAMES = {"car": ("v", "w"), "hovercraft": ("v", "v_z", "w")}
DISTURBANCE_NAMES = {"car": ("d_v", "d_w"), "hovercraft": ("d_v", "d_vz", "d_w")}
GAIN_NAMES = {"car": ("k1", "k2", "k3"), "hovercraft": ("k1", "k2", "k3", "k4")}


class ConfigError(ValueError):
    """A configuration or scenario value is missing, malformed or out of range."""


def validated_vector(name: str, value: Any, length: int, *, positive: bool = False,
            nonnegative: bool = False) -> tuple[float, ...]:
    """Validate a fixed-length finite float vector and return it as a tuple."""
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
        raise ConfigError(f"{name} must be a list of {length} numbers, got {short_repr(value)}")
    if len(value) != length:
        raise ConfigError(f"{name} must have {length} entries, got {len(value)}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"{name} entries must be numbers, got {short_repr(v)}")
        try:
            f = float(v)
        except OverflowError:         # an integer beyond the float range
            f = math.inf
        if not math.isfinite(f):
            raise ConfigError(f"{name} entries must be finite, got {short_repr(v)}")
        if positive and f <= 0:
            raise ConfigError(f"{name} entries must be > 0, got {v!r}")
        if nonnegative and f < 0:
            raise ConfigError(f"{name} entries must be >= 0, got {v!r}")
        out.append(f)
    return tuple(out)


def validated_probability(name: str, value: Any) -> float:
    """A finite number in [0, 1] (thresholds, risk budgets)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            0 <= value <= 1 and math.isfinite(value)):
        raise ConfigError(f"{name} must be a probability in [0, 1], got {short_repr(value)}")
    return float(value)


def short_repr(value: Any) -> str:
    """``repr`` for a one-line error message, bounded in length and nesting (a small YAML
    file can hold a huge structure through aliases, or an integer too long to print)."""
    r = reprlib.Repr()
    r.maxlevel, r.maxstring, r.maxother, r.maxlong = 3, 60, 60, 40
    r.maxlist = r.maxtuple = r.maxdict = r.maxset = r.maxfrozenset = 6
    try:
        return r.repr(value)
    except Exception:                 # e.g. an int beyond Python's digit limit
        return f"<{type(value).__name__}>"


def as_list(value: Any, name: str) -> list:
    """A list or tuple (or numpy array) of a YAML/JSON input as a list; ConfigError naming
    ``name`` for anything else (numpy is recognised without importing it here)."""
    if type(value).__module__ == "numpy" and hasattr(value, "tolist"):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{name} must be a list, got {short_repr(value)}")
    return list(value)


#: Largest YAML document read from a file (scenario, world, config) [bytes]: 1000
#: obstacles take about 50 kB.
MAX_YAML_BYTES = 16 * 1024 * 1024


def read_bounded(path: Path, limit: int, what: str) -> bytes:
    """The bytes of a file a user gives, at most ``limit`` of them (a larger file is refused
    before it is read whole); a missing or unreadable one is a one-line :class:`ConfigError`
    naming it as ``what`` ("scenario file", "map image")."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(limit + 1)
    except FileNotFoundError:
        raise ConfigError(f"{what} {path} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if len(raw) > limit:
        raise ConfigError(f"{what} {path} is larger than the limit of {limit} bytes")
    return raw


def read_yaml_file(path: str | Path, kind: str) -> Any:
    """Read a YAML file a user gives (scenario, world, system config), in one place: the
    bytes (at most :data:`MAX_YAML_BYTES`), decoded as UTF-8, ``yaml.safe_load`` -- every
    failure (missing or unreadable file, not UTF-8, not YAML, nested too deeply, a number
    YAML cannot construct) a :class:`ConfigError` with one line. Returns the document
    (check it is a mapping with :func:`check_document`)."""
    path = Path(path)
    raw = read_bounded(path, MAX_YAML_BYTES, f"{kind} file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{kind} file {path} is not UTF-8 text (byte {raw[exc.start]:#04x} "
                          f"at offset {exc.start})") from None
    try:
        return yaml.safe_load(text)
    except RecursionError:
        raise ConfigError(f"{kind} file {path} is nested too deeply to read") from None
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"{kind} file {path} is not valid YAML: {first}") from None
    except (ValueError, OverflowError) as exc:  # e.g. an integer of more than 4300 digits
        raise ConfigError(f"{kind} file {path} holds a value YAML cannot read: "
                          f"{str(exc).splitlines()[0]}") from None


def check_document(data: Any, kind: str, known: set[str], required: Sequence[str]) -> str:
    """Common checks of a YAML document (scenario, world): a mapping with only known keys,
    the required ones present and a known ``system``; returns the system name."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{kind} must be a YAML mapping, got {type(data).__name__}")
    unknown = set(data) - known
    if unknown:   # keys of any types (1, "b", None): sorted by their text
        raise ConfigError(f"unknown {kind} keys: [{', '.join(sorted(map(short_repr, unknown)))}]")
    system = data.get("system")
    if system not in SYSTEMS:
        raise ConfigError(f"unknown system {short_repr(system)}; expected one of "
                          f"{list(SYSTEMS)}")
    for key in required:
        if key not in data:
            raise ConfigError(f"{kind} is missing {key!r}")
    return system


@dataclass(frozen=True)
class TrainingConfig:
    """Where the training data is sampled: boxes wider than the default uncertainty."""

    error_box: tuple[float, ...]
    disturbance_box: tuple[float, ...]
    trajectories: int = 50_000
    validation: int = 10_000

    def validate(self, system: str) -> None:
        validated_vector("training.error_box", self.error_box, len(ERROR_NAMES[system]), positive=True)
        validated_vector("training.disturbance_box", self.disturbance_box,
                len(DISTURBANCE_NAMES[system]), nonnegative=True)
        if not (0 < self.validation < self.trajectories):
            raise ConfigError("training.validation must be in (0, trajectories)")


@dataclass(frozen=True)
class SystemConfig:
    """Everything about one robot model that the paper's method needs."""

    system: str
    dt: float
    horizon: int
    gains: Mapping[str, float]
    control_low: tuple[float, ...]
    control_high: tuple[float, ...]
    initial_std: tuple[float, ...]
    disturbance_bounds: tuple[float, ...]
    training: TrainingConfig
    #: the initial error is a Gaussian truncated at this many standard deviations per
    #: coordinate (a bounded support: an unreachable region has probability exactly 0);
    #: the excluded tail mass is reported and added to every upper bound
    truncation_sigma: float = 5.0

    @property
    def state_dim(self) -> int:
        return len(STATE_NAMES[self.system])

    @property
    def error_dim(self) -> int:
        return len(ERROR_NAMES[self.system])

    @property
    def control_dim(self) -> int:
        return len(CONTROL_NAMES[self.system])

    @property
    def disturbance_dim(self) -> int:
        return len(DISTURBANCE_NAMES[self.system])

    @property
    def position_dim(self) -> int:
        """Dimension of the space obstacles live in (2: circles, 3: spheres)."""
        return self.state_dim - 1

    @property
    def gain_vector(self) -> tuple[float, ...]:
        return tuple(self.gains[k] for k in GAIN_NAMES[self.system])

    def validate(self) -> "SystemConfig":
        if self.system not in SYSTEMS:
            raise ConfigError(f"unknown system {self.system!r}; expected one of {SYSTEMS}")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ConfigError(f"dt must be a positive number, got {self.dt!r}")
        if not (isinstance(self.horizon, int) and self.horizon > 0):
            raise ConfigError(f"horizon must be a positive integer, got {self.horizon!r}")
        names = GAIN_NAMES[self.system]
        if set(self.gains) != set(names):
            raise ConfigError(f"gains must be exactly {names}, got {sorted(self.gains)}")
        validated_vector("gains", [self.gains[k] for k in names], len(names), positive=True)
        low = validated_vector("control_low", self.control_low, self.control_dim)
        high = validated_vector("control_high", self.control_high, self.control_dim)
        if any(lo >= hi for lo, hi in zip(low, high)):
            raise ConfigError("control_low must be below control_high in every coordinate")
        validated_vector("initial_std", self.initial_std, self.error_dim, positive=True)
        validated_vector("disturbance_bounds", self.disturbance_bounds, self.disturbance_dim,
                nonnegative=True)
        if isinstance(self.truncation_sigma, bool) or not (
                isinstance(self.truncation_sigma, (int, float))
                and math.isfinite(self.truncation_sigma) and 1.0 <= self.truncation_sigma <= 10.0):
            raise ConfigError(f"truncation_sigma must be a number in [1, 10], got "
                              f"{self.truncation_sigma!r}")
        self.training.validate(self.system)
        return self

    def with_uncertainty(self, initial_std: Sequence[float] | None = None,
                         disturbance_bounds: Sequence[float] | None = None) -> "SystemConfig":
        """A copy with another default uncertainty (validated)."""
        changes: dict[str, Any] = {}
        if initial_std is not None:
            changes["initial_std"] = validated_vector("initial_std", list(initial_std), self.error_dim,
                                             positive=True)
        if disturbance_bounds is not None:
            changes["disturbance_bounds"] = validated_vector(
                "disturbance_bounds", list(disturbance_bounds), self.disturbance_dim,
                nonnegative=True)
        return replace(self, **changes).validate()

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, stored in checkpoints and printed by the CLI."""
        return {
            "system": self.system, "dt": self.dt, "horizon": self.horizon,
            "gains": dict(self.gains), "control_low": list(self.control_low),
            "control_high": list(self.control_high), "initial_std": list(self.initial_std),
            "disturbance_bounds": list(self.disturbance_bounds),
            "truncation_sigma": self.truncation_sigma,
            "training": {"error_box": list(self.training.error_box),
                         "disturbance_box": list(self.training.disturbance_box),
                         "trajectories": self.training.trajectories,
                         "validation": self.training.validation},
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "SystemConfig":
        if not isinstance(data, Mapping):
            raise ConfigError("system config must be a mapping")
        system = data.get("system")
        if system not in SYSTEMS:
            raise ConfigError(f"unknown system {system!r}; expected one of {SYSTEMS}")
        try:
            tr = data["training"]
            training = TrainingConfig(
                error_box=tuple(tr["error_box"]),
                disturbance_box=tuple(tr["disturbance_box"]),
                trajectories=_int(tr.get("trajectories", 50_000)),
                validation=_int(tr.get("validation", 10_000)))
            gains = {str(k): _num(v) for k, v in dict(data["gains"]).items()}
            cfg = cls(system=system, dt=_num(data["dt"]), horizon=_int(data["horizon"]),
                      gains=gains, control_low=tuple(data["control_low"]),
                      control_high=tuple(data["control_high"]),
                      initial_std=tuple(data["initial_std"]),
                      disturbance_bounds=tuple(data["disturbance_bounds"]),
                      training=training,
                      truncation_sigma=_num(data.get("truncation_sigma", 5.0)))
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise ConfigError(f"malformed {system} config: {exc!r}") from exc
        return cfg.validate()


def _num(v: Any) -> float:
    """A config number (a boolean is not one: ``float(True)`` would be 1.0)."""
    if isinstance(v, bool):
        raise TypeError(f"a boolean ({v}) where a number is expected")
    return float(v)


def _int(v: Any) -> int:
    if isinstance(v, bool):
        raise TypeError(f"a boolean ({v}) where an integer is expected")
    return int(v)


def load_system_config(system: str, path: str | Path | None = None) -> SystemConfig:
    """Load ``config/<system>.yaml`` (or ``path``) into a validated :class:`SystemConfig`."""
    if system not in SYSTEMS:
        raise ConfigError(f"unknown system {system!r}; expected one of {SYSTEMS}")
    file = Path(path) if path is not None else share_path("config", f"{system}.yaml")
    cfg = SystemConfig.from_dict(read_yaml_file(file, f"{system} config"))
    if cfg.system != system:
        raise ConfigError(f"{file} describes system {cfg.system!r}, not {system!r}")
    return cfg
