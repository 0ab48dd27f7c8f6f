#!/usr/bin/env python3
"""The paper's Fig. 3/4 for both systems: the learned density of the reachable states.

    OMP_NUM_THREADS=1 .venv/bin/python tools/paper_figures.py [--out docs/figures]

For each system, the shipped two-segment scenario (config/scenarios/car_curve_two.yaml,
hovercraft_climb_two.yaml) through `density-planner heatmap` (analysis/heatmap.py): (a)-(d) the
estimated density marginalised to xy at four times, (e) the density along the whole
reference with the obstacles, (f) 300 true-system trajectories. Writes
<out>/<system>/density_xy.png and density_trajectory.png (about 10 s car, 35 s hovercraft).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.analysis.heatmap import render  # noqa: E402
from density_planner_ros.core.world.scenario import load_scenario  # noqa: E402

SCENARIOS = {"car": "car_curve_two.yaml", "hovercraft": "hovercraft_climb_two.yaml"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    args = ap.parse_args()
    for system, name in SCENARIOS.items():
        sc = load_scenario(ROOT / "config" / "scenarios" / name)
        for p in render(sc, make_flow("network", sc.config), Path(args.out) / system):
            print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
