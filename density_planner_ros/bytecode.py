"""Compiled modules in the environment's own cache, whoever starts the process.

``make`` runs every command with ``PYTHONPYCACHEPREFIX=.venv/pycache`` (Makefile), so the
bytecode of the locked packages -- torch's thousand modules that a risk check imports
among them, installed with ``pip --no-compile`` -- is compiled once, into that cache. A
process started another way (``ros2 run``, ``.venv/bin/density-planner`` from a shell)
would not look there: it compiles them again, and where ``PYTHONDONTWRITEBYTECODE`` is
set it does so on every start (2 s of CPU for torch alone, a ``risk`` call of 4.4-5.5 s
instead of 2.2 s). :func:`use_environment_cache` points the interpreter at the cache
when the environment has one and the caller chose none; whether bytecode is written
stays the caller's choice.
"""
from __future__ import annotations

import sys
from pathlib import Path


def use_environment_cache() -> None:
    """Read (and, where writing is on, write) compiled modules under ``<prefix>/pycache``
    when that directory exists and no ``pycache_prefix`` is set. Call it first thing in an
    entry point: it applies to the modules imported after it."""
    if sys.pycache_prefix is None:
        cache = Path(sys.prefix) / "pycache"
        if cache.is_dir():
            sys.pycache_prefix = str(cache)
