"""What every command group shares: the parser class (one-line errors, "did you mean"), the
help layout (every value flag shows its default), input checks, the shipped scenario and
world names, and output.

Nothing here imports numpy, torch or rclpy: a bad flag or a missing file is answered before
any of them is loaded.
"""
from __future__ import annotations

import argparse
import difflib
import json
import os
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from density_planner_ros.core.model.config import read_yaml_file
from density_planner_ros.core.model.defaults import MAX_SAMPLES, MIN_SAMPLES
from density_planner_ros.core.model.names import checkpoint_file
from density_planner_ros.resources import share_path

DATA_DIR = Path("data")
#: Largest true-system Monte Carlo run (ground-truth -n, evaluate --rollouts)
MAX_ROLLOUTS = 100_000_000
#: Where the shipped documents live, by kind, and the command that takes each kind.
KIND_DIRS = {"scenario": ("config", "scenarios"), "world": ("config", "worlds")}
KIND_USE = {"scenario": "risk --scenario", "world": "demo --world"}
KIND_TEXT = {"scenario": "a risk scenario (a reference plan to check)",
             "world": "a world file (a demo's start, goal and obstacles)"}


class UsageError(Exception):
    """Bad user input: reported as one line, exit status 2."""


def did_you_mean(word: str, choices: Iterable[Any]) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``choices``, or ``""``."""
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``prog: error: ...``, exit 2) and a "did you mean"
    for an unknown choice (subcommand, system, estimator, flow)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D102 (argparse API)
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")

    def _check_value(self, action: argparse.Action, value: Any) -> None:
        if action.choices is not None and value not in action.choices:
            choices = list(action.choices)
            raise argparse.ArgumentError(
                action, f"invalid choice: {value!r}{did_you_mean(value, choices)} (choose "
                        f"from {', '.join(map(str, choices))})")


class HelpFormatter(argparse.HelpFormatter):
    """Every flag that takes a value shows its default, unless its help already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (action.option_strings and action.nargs != 0 and "default" not in text
                and action.default not in (None, argparse.SUPPRESS)):
            text += " (default: %(default)s)"
        return text


def add_json(parser: argparse.ArgumentParser, what: str = "the result") -> None:
    parser.add_argument("--json", action="store_true", help=f"print {what} as one JSON object")


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def check_samples(n: int, flag: str = "--samples") -> None:
    if not MIN_SAMPLES <= n <= MAX_SAMPLES:
        raise UsageError(f"{flag} must be in {MIN_SAMPLES}..{MAX_SAMPLES:_}, got {n}")


def check_out_dir(path: str | Path, flag: str = "--out") -> Path:
    """An output directory that can be made and written, checked before any work is done:
    not an existing file, not under a file, in a writable directory."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {path} is a file, not a directory")
    parent = p
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{flag} {path}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: {parent} is not writable")
    return p


def emit(obj: dict[str, Any], as_json: bool, text: Callable[[dict[str, Any]], str]) -> None:
    print(json.dumps(obj) if as_json else text(obj))


# ----------------------------------------------------------------- scenario and world files
def shipped_names(kind: str) -> list[str]:
    """Names of the shipped documents of one kind (``car_rare``, ``car_default``, ...)."""
    try:
        folder = share_path(*KIND_DIRS[kind])
    except FileNotFoundError:
        return []
    return sorted(p.stem for p in folder.glob("*.yaml"))


def _shipped(kind: str, name: str) -> Path | None:
    try:
        return share_path(*KIND_DIRS[kind], f"{Path(name).stem}.yaml")
    except FileNotFoundError:
        return None


def document_kind(data: Any) -> str | None:
    """``scenario`` (reference controls or a path), ``world`` (a goal and a number of
    segments to plan, no reference) or None for anything else."""
    if not isinstance(data, Mapping):
        return None
    if "controls" in data or "path" in data:
        return "scenario"
    if "segments" in data or "goal" in data:
        return "world"
    return None


def input_file(text: str, kind: str, flag: str) -> Path:
    """The file a ``--scenario``/``--world`` names: an existing path, or the name of a
    shipped document (``car_rare``, ``car_rare.yaml``) under config/scenarios/ or
    config/worlds/. A shipped name of the other kind, or a missing file, is a
    :class:`UsageError` that says which command takes it or what was meant."""
    path = Path(text)
    if path.is_file():
        return path
    bare = path.parent == Path(".") and path.suffix in ("", ".yaml")
    if bare:
        found = _shipped(kind, text)
        if found is not None:
            return found
        other = next(k for k in KIND_DIRS if k != kind)
        if _shipped(other, text) is not None:
            raise UsageError(f"{flag} {text}: this is {KIND_TEXT[other]}: use "
                             f"{KIND_USE[other]} {path.stem}")
    if path.exists():
        raise UsageError(f"{flag} {text} is not a file")
    hint = did_you_mean(path.stem, shipped_names(kind)) if bare else ""
    names = ", ".join(shipped_names(kind))
    raise UsageError(f"{kind} file {text} does not exist{hint}" + (
        f" (shipped {kind}s: {names})" if bare and names else ""))


def read_document(text: str, kind: str, flag: str) -> tuple[Path, Any]:
    """:func:`input_file` and its YAML document, refused with the command that takes it
    when it is the other kind of document."""
    path = input_file(text, kind, flag)
    data = read_yaml_file(path, kind)
    found = document_kind(data)
    if found is not None and found != kind:
        raise UsageError(f"{flag} {text}: this is {KIND_TEXT[found]}: use {KIND_USE[found]} "
                         f"{text}")
    return path, data


def robot_arg(text: str, flag: str = "--robot") -> str:
    """A ``--robot``: a robot file, or the name of a shipped one (config/robots/), a typo
    of a name refused with what was meant (before anything heavy is loaded)."""
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.parent != Path("."):
        return text
    try:
        names = sorted(p.stem for p in share_path("config", "robots").glob("*.yaml"))
    except FileNotFoundError:
        return text
    if text not in names:
        raise UsageError(f"{flag} {text}: no such robot{did_you_mean(text, names)} (shipped "
                         f"robots: {', '.join(names)}; or give a robot file)")
    return text


# ----------------------------------------------------------------- checkpoints
def shipped_checkpoint(system: str, arch: str) -> Path:
    """The shipped models/ checkpoint of a system and architecture."""
    return share_path("models", checkpoint_file(system, arch))


def is_shipped_model_file(path: str | Path) -> bool:
    """Whether ``path`` is in the shipped models/ directory (a checkpoint or its manifest),
    which ``train`` and ``calibrate`` overwrite only with ``--force``."""
    try:
        shipped = share_path("models").resolve()
    except FileNotFoundError:
        return False
    return Path(path).resolve().parent == shipped


def checked_out_file(out: str | Path, force: bool, what: str) -> Path:
    """An output checkpoint path, refused (before any work) when it would overwrite a
    shipped one without ``--force``, or cannot be written."""
    p = Path(out)
    if is_shipped_model_file(p) and not force:
        raise UsageError(f"--out {out} is in the shipped models/ directory: {what} would "
                         "overwrite a shipped checkpoint and the manifest; give another "
                         "--out, or --force to replace it")
    if p.is_dir():
        raise UsageError(f"--out {out} is a directory, not a checkpoint file")
    check_out_dir(p.parent, "--out")
    return p
