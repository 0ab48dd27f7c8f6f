"""Settings dataclasses as the one source of names, defaults, ranges and descriptions.

A core settings dataclass declares each field with :func:`setting` (a
``dataclasses.field`` carrying its description, range, choices, unit and whether it may
change at run time); a nested settings dataclass is declared with :func:`nested` and a
parameter-name prefix. :func:`settings_fields` lists the flattened fields (name, type,
default, metadata) of an instance -- the defaults are the instance's values, so a nested
default instance with its own values supplies those -- and :func:`settings_from_values`
builds a validated instance back from flattened values. The ROS nodes turn the listing
into parameters (``nodes/common.py`` ``declare_settings``) and ``tools/node_params.py``
into config/nodes/*.yaml; nothing here imports ROS.

Each node has one top-level parameters dataclass (beside the node) that nests the
settings of its executive and the groups several nodes share; the parameters every node
of a kind has are declared once here (:class:`RobotSettings`,
:func:`diagnostics_setting`, :func:`max_age_setting`, :func:`future_tolerance_setting`).

Metadata keys: ``description`` (one line), ``range`` ``(low, high)`` for numbers (the
dataclass's own ``__post_init__`` remains the authority, e.g. for open intervals),
``choices`` for strings, ``unit`` (appended to the description as ``[unit]``),
``read_only`` (True: only at start-up), ``param`` (the parameter name when it differs
from the field name), ``items`` (the element type of a tuple setting: float, the default,
or str), ``nested`` (a nested settings dataclass) with ``prefix``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import MISSING, dataclass
from typing import Any, Callable, Iterator, Sequence

from density_planner_ros.core.model.config import SYSTEMS, ConfigError


def setting(default: Any = MISSING, description: str = "", *,
            default_factory: Callable[[], Any] | None = None,
            range: tuple[float, float] | None = None,  # noqa: A002 - the metadata's name
            choices: Sequence[str] | None = None, unit: str = "", read_only: bool = False,
            param: str | None = None, items: type = float) -> Any:
    """A dataclass field with the metadata of one setting (module doc)."""
    meta = {"description": description, "range": range,
            "choices": tuple(choices) if choices is not None else None, "unit": unit,
            "read_only": bool(read_only), "param": param, "items": items}
    if default_factory is not None:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def nested(factory: Callable[[], Any], description: str = "", *, prefix: str = "") -> Any:
    """A nested settings dataclass whose fields are named ``prefix + field``."""
    return dataclasses.field(default_factory=factory,
                             metadata={"nested": True, "prefix": prefix,
                                       "description": description})


@dataclass(frozen=True)
class SettingField:
    """One flattened setting of a settings instance."""

    name: str                   #: parameter name (prefix + field name, or ``param``)
    path: tuple[str, ...]       #: attribute path from the top instance
    kind: type                  #: bool, int, float, str or tuple
    default: Any                #: the instance's value
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    items: type = float         #: a tuple's element type: float or str


def _kind(value: Any, name: str) -> type:
    if isinstance(value, bool):
        return bool
    if isinstance(value, int):
        return int
    if isinstance(value, float):
        return float
    if isinstance(value, str):
        return str
    if isinstance(value, (tuple, list)):
        return tuple
    raise ConfigError(f"setting {name}: unsupported type {type(value).__name__}")


def settings_fields(instance: Any, prefix: str = "", path: tuple[str, ...] = ()
                    ) -> Iterator[SettingField]:
    """The flattened settings of a settings dataclass instance (module doc)."""
    if not dataclasses.is_dataclass(instance):
        raise ConfigError(f"{type(instance).__name__} is not a settings dataclass")
    for f in dataclasses.fields(instance):
        meta = f.metadata or {}
        value = getattr(instance, f.name)
        if meta.get("nested"):
            yield from settings_fields(value, prefix + meta.get("prefix", ""), path + (f.name,))
            continue
        if "description" not in meta:
            continue                     # not a setting (internal field)
        name = meta.get("param") or prefix + f.name
        desc = meta.get("description", "")
        if meta.get("unit"):
            desc = f"{desc} [{meta['unit']}]"
        low, high = meta.get("range") or (None, None)
        yield SettingField(name, path + (f.name,), _kind(value, name), value, desc, low,
                           high, meta.get("choices"), bool(meta.get("read_only")),
                           meta.get("items") or float)


def settings_from_values(instance: Any, values: dict[str, Any], prefix: str = "") -> Any:
    """A new instance of ``instance``'s class with the flattened ``values`` (by parameter
    name) replacing its values; the dataclasses validate (``ConfigError`` otherwise)."""
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(instance):
        meta = f.metadata or {}
        value = getattr(instance, f.name)
        if meta.get("nested"):
            new = settings_from_values(value, values, prefix + meta.get("prefix", ""))
            if new is not value:
                changes[f.name] = new
            continue
        if "description" not in meta:
            continue
        name = meta.get("param") or prefix + f.name
        if name in values:
            v = values[name]
            if isinstance(value, tuple):
                v = tuple(v)
            elif isinstance(value, float) and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if v != value:
                changes[f.name] = v
    if not changes:
        return instance
    try:
        return dataclasses.replace(instance, **changes)
    except TypeError as exc:
        raise ConfigError(str(exc)) from exc


def settings_values(instance: Any) -> dict[str, Any]:
    """Flattened parameter name -> value of an instance."""
    return {f.name: f.default for f in settings_fields(instance)}


def validate_settings(instance: Any) -> None:
    """Check every (non-nested) setting of ``instance`` against its metadata: its type
    (an int is accepted where a float is declared), range and choices. Raises a one-line
    :class:`ConfigError`. For dataclasses whose ``__post_init__`` has nothing else to
    check."""
    for f in dataclasses.fields(instance):
        meta = f.metadata or {}
        if meta.get("nested") or "description" not in meta:
            continue
        value = getattr(instance, f.name)
        default = f.default if f.default is not MISSING else (
            f.default_factory() if f.default_factory is not MISSING else value)
        kind = _kind(default, f.name)
        name = meta.get("param") or f.name
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            object.__setattr__(instance, f.name, float(value))
            value = float(value)
        ok = isinstance(value, kind) and not (kind is not bool and isinstance(value, bool))
        if not ok:
            raise ConfigError(f"{name} must be a {kind.__name__}, got {value!r:.60}")
        if kind in (int, float):
            if not math.isfinite(float(value)):
                raise ConfigError(f"{name} must be a finite number, got {value!r}")
            low, high = meta.get("range") or (None, None)
            if (low is not None and value < low) or (high is not None and value > high):
                raise ConfigError(f"{name} must be in {low:g}..{high:g}, got {value!r}"
                                  if low is not None and high is not None else
                                  f"{name} is out of range: {value!r}")
        if kind is str and meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"{name} must be one of {list(meta['choices'])}, got {value!r}")


# ----------------------------------------------------------------- shared by the nodes
@dataclass(frozen=True)
class RobotSettings:
    """``robot`` and its older alias ``system``: the robot a node runs."""

    system: str = setting("car", "Shipped robot, the older spelling of robot (used where "
                          "robot is empty)", choices=SYSTEMS, read_only=True)
    robot: str = setting("", "Robot: a name of config/robots/ or a robot file "
                         "(docs/robots.md); selects the kinematics, controller, checkpoint "
                         "and state/control layout; empty: system", read_only=True)

    def __post_init__(self) -> None:
        validate_settings(self)

    @property
    def name(self) -> str:
        """The robot to load (``load_system_config``): ``robot``, else ``system``."""
        return self.robot or self.system


def diagnostics_setting() -> Any:
    """``diagnostics_period``: how often a node publishes /diagnostics."""
    return setting(1.0, "Publish /diagnostics this often [s]; 0 = never", range=(0.0, 3600.0),
                   read_only=True)


def max_age_setting(note: str = "") -> Any:
    """``max_age``: the freshness rule's age limit
    (``core/executive/certificate.py`` ``stamp_problem_ns``); ``note`` says which inputs
    it applies to where that is not all of them."""
    return setting(5.0, "A state estimate, plan or report stamped more than this before now "
                   "is stale and refused; an unstamped one (stamp 0) counts from its arrival"
                   + (f" ({note})" if note else ""), unit="s", range=(0.001, 1e6))


def future_tolerance_setting() -> Any:
    """``future_tolerance``: the freshness rule's allowance for clock skew."""
    return setting(0.5, "Allowance for clock skew: stamps up to this far after now are "
                   "accepted, later ones refused", unit="s", range=(0.0, 3600.0))
