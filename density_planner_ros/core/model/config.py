"""Typed, validated robot configuration loaded from a robot file
(``config/robots/<name>.yaml`` or any file of that schema, docs/robots.md).

One :class:`SystemConfig` object is shared by the dynamics, the data generator,
the network, the estimators, the planner and the nodes, so every part agrees on
the kinematics, the controller, limits and the default uncertainty.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence


from density_planner_ros.core.model.inputs import (  # noqa: F401  (re-exported)
    MAX_YAML_BYTES, ConfigError, as_list, read_bounded, read_yaml_file, short_repr,
    validated_probability, validated_vector)
from density_planner_ros.resources import share_path
from density_planner_ros.core.model.names import ARCHITECTURES

#: The shipped robots (config/robots/<name>.yaml): the paper's two.
SYSTEMS = ("car", "hovercraft")

#: Kinematic models: the names of the state, kinematic error, control and disturbance
#: coordinates, in the order used everywhere (the disturbance enters the control).
KINEMATICS: dict[str, dict[str, tuple[str, ...]]] = {
    "unicycle": {"state": ("x", "y", "theta"), "error": ("e_x", "e_y", "e_theta"),
                 "control": ("v", "w"), "disturbance": ("d_v", "d_w")},
    "hovercraft": {"state": ("x", "y", "z", "theta"), "error": ("e_x", "e_y", "e_z", "e_theta"),
                   "control": ("v", "v_z", "w"), "disturbance": ("d_v", "d_vz", "d_w")},
}

#: Tracking controllers: their parameters per kinematic model, and the coordinates of
#: controller state they add to the error (an actuator lag's actual-minus-reference
#: controls). ``kanayama``: the paper's Lyapunov controller; ``pure_pursuit``: a
#: Nav2-like regulated pure pursuit with a first-order actuator lag.
CONTROLLERS: dict[str, dict[str, Any]] = {
    "kanayama": {"params": {"unicycle": ("k1", "k2", "k3"),
                            "hovercraft": ("k1", "k2", "k3", "k4")},
                 "extra_error": ()},
    "pure_pursuit": {"params": {"unicycle": ("lookahead_time", "min_lookahead",
                                             "max_lookahead", "speed_gain", "min_turn_radius",
                                             "actuator_lag")},
                     "extra_error": ("e_v", "e_w")},
    "identified": {"params": {"unicycle": ()}, "extra_error": ()},
}

#: The actuator state an identified loop may carry (its measured controls minus the
#: reference's, from the odometry's twist).
IDENTIFIED_EXTRA_STATE = ("e_v", "e_w")

#: Initial-uncertainty and disturbance models the estimators support.
INITIAL_MODELS = ("truncated_gaussian",)
DISTURBANCE_MODELS = ("uniform", "truncated_gaussian")

def check_document(data: Any, kind: str, known: set[str], required: Sequence[str]) -> str:
    """Common checks of a YAML document (scenario, world): a mapping with only known keys,
    the required ones present and a ``system`` naming a robot (a name of config/robots/,
    checked when it is loaded); returns the robot's name."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{kind} must be a YAML mapping, got {type(data).__name__}")
    unknown = set(data) - known
    if unknown:   # keys of any types (1, "b", None): sorted by their text
        raise ConfigError(f"unknown {kind} keys: [{', '.join(sorted(map(short_repr, unknown)))}]")
    system = data.get("system")
    if not isinstance(system, str) or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", system):
        raise ConfigError(f"unknown system {short_repr(system)}; expected a robot of "
                          f"config/robots/ (shipped: {list(SYSTEMS)})")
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

    def validate(self, error_dim: int, disturbance_dim: int) -> None:
        validated_vector("training.error_box", self.error_box, error_dim, positive=True)
        validated_vector("training.disturbance_box", self.disturbance_box, disturbance_dim,
                         nonnegative=True)
        if not (0 < self.validation < self.trajectories):
            raise ConfigError("training.validation must be in (0, trajectories)")


#: The network architectures a robot file describes (core.density.network.ARCHITECTURES)
#: and the shape keys of each.
NETWORK_KEYS = ("checkpoint", "hidden", "layers", "skip")


@dataclass(frozen=True)
class NetworkShape:
    """One architecture's network of a robot: its checkpoint file (relative to the
    package's models/ directory for a shipped robot, to the robot file's directory
    otherwise) and the shape it must have."""

    checkpoint: str
    hidden: int = 128
    layers: int = 3
    skip: str = "none"

    def to_dict(self) -> dict[str, Any]:
        return {"checkpoint": self.checkpoint, "hidden": self.hidden, "layers": self.layers,
                "skip": self.skip}


@dataclass(frozen=True)
class SystemConfig:
    """Everything about one robot that the density depends on (a robot file,
    ``config/robots/<name>.yaml``, docs/robots.md): its kinematics, tracking controller,
    limits, footprint, time step and horizon, uncertainty models, training box and
    network. ``system`` is the robot's name, which scenarios, messages and checkpoints
    carry."""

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
    #: kinematic model (:data:`KINEMATICS`)
    kinematics: str = "unicycle"
    #: tracking controller (:data:`CONTROLLERS`); ``gains`` are its parameters
    controller: str = "kanayama"
    #: the robot's radius against an occupancy grid [m] (a scenario may give its own)
    footprint_radius: float = 0.0
    #: the largest initial error std per coordinate a check accepts (its support beyond
    #: the training box is followed on the closed-loop model); None: ``initial_std``
    max_initial_std: tuple[float, ...] | None = None
    initial_model: str = "truncated_gaussian"
    disturbance_model: str = "uniform"
    #: the networks by architecture (``trajectory``, ``time``); empty: none named
    network: Mapping[str, NetworkShape] = field(default_factory=dict)
    #: directory the robot file's relative checkpoint names are resolved in (None: the
    #: package's models/ directory)
    base_dir: str | None = None
    #: the ``identified`` controller's checkpoint (``checkpoint``, its ``sha256``, the
    #: ``inputs`` it reads, its shape); None for the other controllers
    identified: Mapping[str, Any] | None = None
    #: how an identified robot was identified (provenance, fit quality): carried, not read
    identification: Mapping[str, Any] | None = None

    @property
    def state_names(self) -> tuple[str, ...]:
        return KINEMATICS[self.kinematics]["state"]

    @property
    def error_names(self) -> tuple[str, ...]:
        """The kinematic error, then the controller's own state (an actuator lag's)."""
        extra = CONTROLLERS[self.controller]["extra_error"]
        if self.controller == "identified" and self.identified is not None:
            # an identified loop with an actuator state names it (identify writes it)
            extra = tuple(self.identified.get("extra_state", ()))
        return KINEMATICS[self.kinematics]["error"] + extra

    @property
    def control_names(self) -> tuple[str, ...]:
        return KINEMATICS[self.kinematics]["control"]

    @property
    def disturbance_names(self) -> tuple[str, ...]:
        return KINEMATICS[self.kinematics]["disturbance"]

    @property
    def gain_names(self) -> tuple[str, ...]:
        return CONTROLLERS[self.controller]["params"][self.kinematics]

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def error_dim(self) -> int:
        return len(self.error_names)

    @property
    def control_dim(self) -> int:
        return len(self.control_names)

    @property
    def disturbance_dim(self) -> int:
        return len(self.disturbance_names)

    @property
    def position_dim(self) -> int:
        """Dimension of the space obstacles live in (2: circles, 3: spheres)."""
        return self.state_dim - 1

    @property
    def planar(self) -> bool:
        """Whether the robot moves in the plane (occupancy grids and paths apply)."""
        return self.position_dim == 2

    @property
    def gain_vector(self) -> tuple[float, ...]:
        return tuple(self.gains[k] for k in self.gain_names)

    @property
    def supported_initial_std(self) -> tuple[float, ...]:
        """The largest initial error std per coordinate a check accepts."""
        return self.initial_std if self.max_initial_std is None else self.max_initial_std

    def validate(self) -> "SystemConfig":
        """Every field checked, the first inconsistent one named (:class:`ConfigError`)."""
        if not isinstance(self.system, str) or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*",
                                                                self.system):
            raise ConfigError(f"system (the robot's name) must be a word of letters, digits "
                              f"and _, got {short_repr(self.system)}")
        _known("kinematics", self.kinematics, KINEMATICS, "model")
        _known("controller", self.controller, CONTROLLERS, "controller")
        if self.kinematics not in CONTROLLERS[self.controller]["params"]:
            raise ConfigError(f"controller: {self.controller} is not available for "
                              f"{self.kinematics} kinematics")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ConfigError(f"dt must be a positive number, got {self.dt!r}")
        if not (isinstance(self.horizon, int) and self.horizon > 0):
            raise ConfigError(f"horizon must be a positive integer, got {self.horizon!r}")
        self._validate_controller()
        self._validate_limits()
        self._validate_uncertainty()
        for arch, shape in self.network.items():
            _validate_network(arch, shape)
        return self

    def _validate_controller(self) -> None:
        names = self.gain_names
        if not isinstance(self.gains, Mapping) or set(self.gains) != set(names):
            raise ConfigError(f"gains must be exactly {names} for the {self.controller} "
                              f"controller, got {sorted(map(str, self.gains))}")
        for k in names:
            validated_vector(f"gains.{k}", [self.gains[k]], 1, nonnegative=True)
        if self.controller == "kanayama":
            validated_vector("gains", [self.gains[k] for k in names], len(names),
                             positive=True)
        elif self.controller == "pure_pursuit":
            self._validate_pure_pursuit()
        if (self.identified is not None) != (self.controller == "identified"):
            raise ConfigError("identified: the section belongs to (and is required by) the "
                              "identified controller")
        if self.identified is not None:
            for key in ("checkpoint", "sha256"):
                if not isinstance(self.identified.get(key), str) or not self.identified[key]:
                    raise ConfigError(f"identified.{key} must be a string (written by "
                                      f"density-planner identify)")
            self._validate_identified_lag()

    def _validate_limits(self) -> None:
        low = validated_vector("control_low", self.control_low, self.control_dim)
        high = validated_vector("control_high", self.control_high, self.control_dim)
        if any(lo >= hi for lo, hi in zip(low, high)):
            raise ConfigError("control_low must be below control_high in every coordinate")
        if low[0] < 0:
            raise ConfigError(f"control_low: the reference speed must be >= 0 (a tracking "
                              f"controller follows forward motion), got {low[0]!r}")
        if isinstance(self.footprint_radius, bool) or not (
                isinstance(self.footprint_radius, (int, float))
                and 0 <= self.footprint_radius <= 5.0):
            raise ConfigError(f"footprint_radius must be a number of metres in [0, 5], got "
                              f"{short_repr(self.footprint_radius)}")

    def _validate_uncertainty(self) -> None:
        """The uncertainty models and the default uncertainty, inside the training box."""
        std = validated_vector("initial_std", self.initial_std, self.error_dim, positive=True)
        bounds = validated_vector("disturbance_bounds", self.disturbance_bounds,
                                  self.disturbance_dim, nonnegative=True)
        if isinstance(self.truncation_sigma, bool) or not (
                isinstance(self.truncation_sigma, (int, float))
                and math.isfinite(self.truncation_sigma) and 1.0 <= self.truncation_sigma <= 10.0):
            raise ConfigError(f"truncation_sigma must be a number in [1, 10], got "
                              f"{self.truncation_sigma!r}")
        if self.max_initial_std is not None:
            top = validated_vector("max_initial_std", self.max_initial_std, self.error_dim,
                                   positive=True)
            for name, s, t in zip(self.error_names, std, top):
                if s > t:
                    raise ConfigError(f"initial_std: {name} {s:g} exceeds max_initial_std "
                                      f"{t:g}")
        _known("initial_model", self.initial_model, INITIAL_MODELS, "model")
        _known("disturbance_model", self.disturbance_model, DISTURBANCE_MODELS, "model")
        self.training.validate(self.error_dim, self.disturbance_dim)
        # the default uncertainty must lie inside the box the network learned
        box = self.training.error_box
        for name, s, b in zip(self.error_names, std, box):
            if self.truncation_sigma * s > b + 1e-12:
                raise ConfigError(
                    f"training.error_box: {name} +-{b:g} is too small for the default "
                    f"initial_std {s:g} at {self.truncation_sigma:g} sigma "
                    f"(+-{self.truncation_sigma * s:g})")
        for name, d, b in zip(self.disturbance_names, bounds, self.training.disturbance_box):
            if d > b + 1e-12:
                raise ConfigError(f"training.disturbance_box: {name} +-{b:g} is smaller than "
                                  f"disturbance_bounds {d:g}")

    def _validate_identified_lag(self) -> None:
        """An identified actuator state is (e_v, e_w) with a lag of at least dt each; a
        command range is a low and a high (v, omega) row, low below high."""
        commands = self.identified.get("command_range")
        if commands is not None:
            if not (isinstance(commands, (list, tuple)) and len(commands) == 2):
                raise ConfigError(f"identified.command_range must be [[v, omega] low, "
                                  f"[v, omega] high], got {short_repr(commands)}")
            low = validated_vector("identified.command_range[0]", commands[0], 2)
            high = validated_vector("identified.command_range[1]", commands[1], 2)
            if any(lo >= hi for lo, hi in zip(low, high)):
                raise ConfigError("identified.command_range: the low row must be below the "
                                  "high row in both controls")
        extra = tuple(self.identified.get("extra_state", ()))
        if extra not in ((), IDENTIFIED_EXTRA_STATE):
            raise ConfigError(f"identified.extra_state must be {list(IDENTIFIED_EXTRA_STATE)} "
                              f"or absent, got {short_repr(list(extra))}")
        lag = self.identified.get("actuator_lag")
        if not extra:
            if lag is not None:
                raise ConfigError("identified.actuator_lag needs identified.extra_state")
            return
        lag = validated_vector("identified.actuator_lag", lag, 2, positive=True)
        if min(lag) < self.dt:
            raise ConfigError(f"identified.actuator_lag {list(lag)} s must be at least dt "
                              f"{self.dt:g} s (an Euler step of a faster lag overshoots)")

    def _validate_pure_pursuit(self) -> None:
        g = self.gains
        for k in ("lookahead_time", "min_lookahead", "max_lookahead", "min_turn_radius",
                  "actuator_lag"):
            if not g[k] > 0:
                raise ConfigError(f"gains.{k} must be > 0 for the pure_pursuit controller, "
                                  f"got {g[k]!r}")
        if g["min_lookahead"] > g["max_lookahead"]:
            raise ConfigError("gains.min_lookahead must be at most gains.max_lookahead")
        if g["actuator_lag"] < self.dt:
            raise ConfigError(f"gains.actuator_lag {g['actuator_lag']:g} s must be at least "
                              f"dt {self.dt:g} s (an Euler step of a faster lag overshoots)")

    def initial_std_of(self, value: Any) -> tuple[float, ...]:
        """A scenario's or world's ``initial_std`` (None: the robot's default): one std per
        error coordinate, or one per kinematic error coordinate, the controller's own state
        then taking the robot's defaults (a scenario of the car runs on a robot whose
        controller has an actuator lag)."""
        if value is None:
            return tuple(self.initial_std)
        values = as_list(value, "initial_std")
        kinematic = len(KINEMATICS[self.kinematics]["error"])
        if len(values) == kinematic < self.error_dim:
            values = values + list(self.initial_std[kinematic:])
        return validated_vector("initial_std", values, self.error_dim, positive=True)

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
        """Plain-data form: a robot file's keys (what :meth:`from_dict` reads), stored in
        checkpoints and printed by the CLI."""
        out = {
            "system": self.system, "kinematics": self.kinematics,
            "controller": self.controller, "dt": self.dt, "horizon": self.horizon,
            "gains": dict(self.gains), "control_low": list(self.control_low),
            "control_high": list(self.control_high),
            "footprint_radius": self.footprint_radius,
            "initial_model": self.initial_model, "initial_std": list(self.initial_std),
            "disturbance_model": self.disturbance_model,
            "disturbance_bounds": list(self.disturbance_bounds),
            "truncation_sigma": self.truncation_sigma,
            "training": {"error_box": list(self.training.error_box),
                         "disturbance_box": list(self.training.disturbance_box),
                         "trajectories": self.training.trajectories,
                         "validation": self.training.validation},
        }
        if self.max_initial_std is not None:
            out["max_initial_std"] = list(self.max_initial_std)
        if self.network:
            out["network"] = {k: v.to_dict() for k, v in self.network.items()}
        if self.identified is not None:
            out["identified"] = dict(self.identified)
        if self.identification is not None:
            out["identification"] = dict(self.identification)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base_dir: str | Path | None = None
                  ) -> "SystemConfig":
        """A robot from its file's mapping (docs/robots.md), validated; every unknown or
        malformed key is refused by name."""
        if not isinstance(data, Mapping):
            raise ConfigError("a robot file must be a YAML mapping")
        unknown = set(data) - ROBOT_KEYS
        if unknown:
            raise ConfigError(f"unknown robot file keys: "
                              f"[{', '.join(sorted(map(short_repr, unknown)))}]")
        for key in ("system", "dt", "horizon", "gains", "control_low", "control_high",
                    "initial_std", "disturbance_bounds", "training"):
            if key not in data:
                raise ConfigError(f"the robot file is missing {key!r}")
        tr = data["training"]
        if not isinstance(tr, Mapping):
            raise ConfigError(f"training must be a mapping, got {short_repr(tr)}")
        if set(tr) - TRAINING_KEYS:
            raise ConfigError(f"unknown training keys: "
                              f"[{', '.join(sorted(map(short_repr, set(tr) - TRAINING_KEYS)))}]")
        for key in ("error_box", "disturbance_box"):
            if key not in tr:
                raise ConfigError(f"training is missing {key!r}")
        if not isinstance(data["gains"], Mapping):
            raise ConfigError(f"gains must be a mapping, got {short_repr(data['gains'])}")
        training = TrainingConfig(
            error_box=_vector("training.error_box", tr["error_box"]),
            disturbance_box=_vector("training.disturbance_box", tr["disturbance_box"]),
            trajectories=_int("training.trajectories", tr.get("trajectories", 50_000)),
            validation=_int("training.validation", tr.get("validation", 10_000)))
        gains = {str(k): _num(f"gains.{k}", v) for k, v in data["gains"].items()}
        net = data.get("network", {})
        if not isinstance(net, Mapping):
            raise ConfigError(f"network must be a mapping, got {short_repr(net)}")
        network = {str(arch): _network_shape(str(arch), shape) for arch, shape in net.items()}
        top = data.get("max_initial_std")
        cfg = cls(system=data["system"], dt=_num("dt", data["dt"]),
                  horizon=_int("horizon", data["horizon"]), gains=gains,
                  control_low=_vector("control_low", data["control_low"]),
                  control_high=_vector("control_high", data["control_high"]),
                  initial_std=_vector("initial_std", data["initial_std"]),
                  disturbance_bounds=_vector("disturbance_bounds", data["disturbance_bounds"]),
                  training=training,
                  truncation_sigma=_num("truncation_sigma", data.get("truncation_sigma", 5.0)),
                  kinematics=data.get("kinematics", "unicycle"),
                  controller=data.get("controller", "kanayama"),
                  footprint_radius=_num("footprint_radius", data.get("footprint_radius", 0.0)),
                  max_initial_std=None if top is None else _vector("max_initial_std", top),
                  initial_model=data.get("initial_model", "truncated_gaussian"),
                  disturbance_model=data.get("disturbance_model", "uniform"),
                  network=network, base_dir=None if base_dir is None else str(base_dir),
                  identified=_mapping("identified", data.get("identified")),
                  identification=_mapping("identification", data.get("identification")))
        return cfg.validate()

    def checkpoint_path(self, arch: str) -> Path | None:
        """The robot's checkpoint of architecture ``arch`` (None: the file names none)."""
        shape = self.network.get(arch)
        if shape is None:
            return None
        if self.base_dir is not None:
            return Path(self.base_dir) / shape.checkpoint
        return share_path("models", shape.checkpoint)


#: Keys of a robot file (docs/robots.md).
ROBOT_KEYS = {"system", "kinematics", "controller", "dt", "horizon", "gains", "control_low",
              "control_high", "footprint_radius", "initial_model", "initial_std",
              "max_initial_std", "disturbance_model", "disturbance_bounds",
              "truncation_sigma", "training", "network", "identified", "identification"}
TRAINING_KEYS = {"error_box", "disturbance_box", "trajectories", "validation"}


def _known(field_name: str, value: Any, choices: Any, what: str) -> None:
    """A robot file's choice among ``choices`` (a registry's names), or the field named."""
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"{field_name}: unknown {what} {short_repr(value)}; expected one "
                          f"of {list(choices)}")


def _vector(name: str, value: Any) -> tuple:
    """A list of a robot file as a tuple (its entries are checked by ``validate``)."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{name} must be a list of numbers, got {short_repr(value)}")
    return tuple(value)


def _num(name: str, v: Any) -> float:
    """A config number (a boolean is not one: ``float(True)`` would be 1.0)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{name} must be a number, got {short_repr(v)}")
    f = float(v)
    if not math.isfinite(f):
        raise ConfigError(f"{name} must be finite, got {short_repr(v)}")
    return f


def _mapping(name: str, v: Any) -> dict[str, Any] | None:
    """An optional mapping of a robot file (None when absent)."""
    if v is None:
        return None
    if not isinstance(v, Mapping):
        raise ConfigError(f"{name} must be a mapping, got {short_repr(v)}")
    return dict(v)


def _int(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{name} must be an integer, got {short_repr(v)}")
    return v


def _network_shape(arch: str, data: Any) -> NetworkShape:
    if not isinstance(data, Mapping):
        raise ConfigError(f"network.{arch} must be a mapping, got {short_repr(data)}")
    unknown = set(data) - set(NETWORK_KEYS)
    if unknown:
        raise ConfigError(f"unknown network.{arch} keys: "
                          f"[{', '.join(sorted(map(short_repr, unknown)))}]")
    if "checkpoint" not in data:
        raise ConfigError(f"network.{arch} is missing 'checkpoint'")
    return NetworkShape(checkpoint=data["checkpoint"],
                        hidden=_int(f"network.{arch}.hidden", data.get("hidden", 128)),
                        layers=_int(f"network.{arch}.layers", data.get("layers", 3)),
                        skip=data.get("skip", "none"))


def _validate_network(arch: str, shape: NetworkShape) -> None:
    if arch not in ARCHITECTURES:
        raise ConfigError(f"network: unknown architecture {short_repr(arch)}; expected one "
                          f"of {list(ARCHITECTURES)}")
    if not isinstance(shape.checkpoint, str) or not shape.checkpoint:
        raise ConfigError(f"network.{arch}.checkpoint must be a file name, got "
                          f"{short_repr(shape.checkpoint)}")
    if shape.hidden < 1 or shape.layers < 1:
        raise ConfigError(f"network.{arch}.hidden and layers must be >= 1")
    if shape.skip not in ("none", "bilinear") or (shape.skip != "none" and arch != "trajectory"):
        raise ConfigError(f"network.{arch}.skip: {short_repr(shape.skip)} is not available "
                          f"for the {arch} architecture")


def robot_file(robot: str | Path) -> Path:
    """The file of a robot given by name (``config/robots/<name>.yaml``) or path (anything
    with a / or ending in .yaml)."""
    text = str(robot)
    if "/" in text or text.endswith((".yaml", ".yml")):
        return Path(text)
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", text):
        raise ConfigError(f"unknown system {short_repr(text)}: give a robot name of "
                          f"config/robots/ or a robot file")
    try:
        return share_path("config", "robots", f"{text}.yaml")
    except FileNotFoundError:
        raise ConfigError(f"unknown system {text!r}: no robot file config/robots/{text}.yaml "
                          f"(shipped: {list(SYSTEMS)}; or give a robot file)") from None


def load_robot(robot: str | Path) -> SystemConfig:
    """A robot by name (``config/robots/<name>.yaml``) or file, validated."""
    file = robot_file(robot)
    shipped = not ("/" in str(robot) or str(robot).endswith((".yaml", ".yml")))
    cfg = SystemConfig.from_dict(read_yaml_file(file, "robot"),
                                 None if shipped else file.resolve().parent)
    if shipped and cfg.system != str(robot):
        raise ConfigError(f"{file} describes robot {cfg.system!r}, not {robot!r}")
    return cfg


def load_system_config(system: str, path: str | Path | None = None) -> SystemConfig:
    """The robot ``system`` (a name of config/robots/ or a robot file), or the robot file
    ``path``, which must describe ``system``."""
    if path is None:
        return load_robot(system)
    cfg = load_robot(Path(path))
    if cfg.system != system:
        raise ConfigError(f"{path} describes robot {cfg.system!r}, not {system!r}")
    return cfg
