"""density-planner: collision risk of planned motion from a learned flow and density, the
closed-loop demo, evaluations, and ros2 tool stand-ins.

Subcommands print human-readable text by default and one JSON object with --json. Errors
in user input exit with status 2 and a one-line reason on stderr.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from density_planner_ros.cli import bags, demo, evaluation, model, risk, robots, ros2
from density_planner_ros.cli.common import Parser, UsageError
from density_planner_ros.cli.ros2 import daemon, graph_daemon
from density_planner_ros.core.model.config import ConfigError

#: The command groups, in the order ``--help`` lists their commands.
GROUPS = (model, risk, demo, evaluation, bags, robots, ros2)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser: each command group adds its own sub-parsers."""
    p = Parser(prog="density-planner", description=__doc__,
               formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="command",
                           parser_class=Parser)
    for group in GROUPS:
        group.add_parsers(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.command == "daemon" and args.daemon_verb == "serve":
        return graph_daemon.serve(Path(args.socket), main, graph_daemon.idle_timeout())
    if daemon.use_daemon(args):
        code = graph_daemon.forward(argv)
        if code is not None:
            return code
    try:
        return int(args.func(args) or 0)
    except (UsageError, ConfigError, FileNotFoundError) as exc:   # CheckpointError included
        print(f"density-planner {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        # Ctrl-C, or kill/timeout where a command maps them (cli/demo.py), raised inside a
        # library that turned it into an error of its own
        interrupt = _interrupt_behind(exc)
        if interrupt is None:
            raise
        return _interrupted(args.command, interrupt)
    except KeyboardInterrupt as exc:
        return _interrupted(args.command, exc)


def _interrupt_behind(exc: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt that caused ``exc`` (its ``__cause__``/``__context__`` chain)."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def _interrupted(command: str, exc: KeyboardInterrupt) -> int:
    print(f"density-planner {command}: interrupted ({exc or 'SIGINT'})", file=sys.stderr)
    return 130


if __name__ == "__main__":
    sys.exit(main())
