"""Validated user input, before it means anything: one-line :class:`ConfigError` for a
malformed vector, probability or YAML file (scenarios, worlds, robot files, maps).

Kept apart from the robot configuration (:mod:`.config`, which re-exports these names)
so that the readers of every file kind share one set of checks.
"""
from __future__ import annotations

import math
import reprlib
from pathlib import Path
from typing import Any, Sequence

import yaml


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
        raise ConfigError(f"{kind} file {path} is not UTF-8 text (at byte offset "
                          f"{exc.start})") from None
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
