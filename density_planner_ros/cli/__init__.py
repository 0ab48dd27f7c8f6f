"""``density-planner``: the command line (one module per command group)."""
from density_planner_ros.cli.main import main

__all__ = ["main"]
