"""``density-planner``: the command line (one module per command group)."""
from density_planner_ros.bytecode import use_environment_cache

use_environment_cache()       # before the command modules and what they import

from density_planner_ros.cli.main import main  # noqa: E402

__all__ = ["main"]
