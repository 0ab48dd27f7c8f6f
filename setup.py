"""ament_python / pip build of density_planner_ros.

The same data files land in ``share/density_planner_ros`` under colcon and under a pip
install (relative to the environment prefix), so one lookup finds them
(:mod:`density_planner_ros.resources`).
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "density_planner_ros"


def share(subdir: str, pattern: str) -> tuple[str, list[str]]:
    return (f"share/{PACKAGE}/{subdir}".rstrip("/"), sorted(glob(pattern)))


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        share("", "package.xml"),
        share("config", "config/*.yaml"),
        share("config/robots", "config/robots/*.yaml"),
        share("config/scenarios", "config/scenarios/*.yaml"),
        share("config/nodes", "config/nodes/*.yaml"),
        share("config/worlds", "config/worlds/*.yaml"),
        share("config/maps", "config/maps/*"),            # office.pgm + .yaml (map_server)
        share("config/views", "config/views/*"),    # the RViz config and Foxglove layout
        share("models", "models/*.pt"),
        share("launch", "launch/*.launch.py"),
        share("bags", "bags/*_demo.mcap"),  # the shipped runs, not bags/<system>_last_run.mcap
    ],
    install_requires=["numpy", "scipy", "pyyaml", "torch", "tqdm", "matplotlib", "casadi", "mcap",
                      "mcap-ros2-support"],
    zip_safe=False,
    description="Online collision-risk checking and replanning from a learned reachable-state density",
    license="MIT",
    entry_points={
        "console_scripts": [
            "density-planner = density_planner_ros.cli:main",
            "simulator = density_planner_ros.nodes.simulator:main",
            "reference_planner = density_planner_ros.nodes.reference_planner:main",
            "risk_estimator = density_planner_ros.nodes.risk_estimator:main",
            "replanner = density_planner_ros.nodes.replanner:main",
            "mcap_recorder = density_planner_ros.nodes.mcap_recorder:main",
            "mcap_replay = density_planner_ros.nodes.mcap_replay:main",
            "lifecycle_manager = density_planner_ros.nodes.lifecycle_manager:main",
            "path_monitor = density_planner_ros.nodes.path_monitor:main",
            "grid_navigator = density_planner_ros.nodes.grid_navigator:main",
        ],
    },
)
