"""``python -m density_planner_ros.cli``: the same as ``density-planner``."""
import sys

from density_planner_ros.cli.main import main

sys.exit(main())
