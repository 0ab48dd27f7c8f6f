#!/usr/bin/env python3
"""The path-monitor picture of the README and docs/nav2_monitor.md: two grid-planner paths
on the office map, checked as the path_monitor node checks a nav_msgs/Path.

    OMP_NUM_THREADS=1 .venv/bin/python tools/nav2_monitor_figure.py [--out docs/nav2_monitor.png]

The same start and goal; the shortest path at 0.2 m clearance (footprint 0.15 m: it cuts
the doorway's jamb) and the one the planner gives with its clearance cost (weight 5, the
middle of the doorway). Each is drawn segment by segment, coloured by that segment's
upper risk bound, with samples of the learned reachable set (the flow model's pushed
initial uncertainty) every 10th step; the title of each panel is the monitor's verdict.
Prints both results.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from density_planner_ros.core.model.config import load_system_config  # noqa: E402
from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.planning.grid_planner import plan_grid_path  # noqa: E402
from density_planner_ros.core.world.occupancy import load_map_yaml  # noqa: E402
from density_planner_ros.core.executive.path_monitor import (PathInput, PathMonitor,  # noqa: E402
                                                   PathMonitorSettings)
from density_planner_ros.core.risk import make_estimator, reachable_points  # noqa: E402

START, GOAL = (5.4, 7.2), (9.0, 9.0)
PLANS = (("shortest, 0.2 m clearance", {"clearance": 0.2}),
         ("with the clearance cost (weight 5)", {"clearance": 0.2, "clearance_weight": 5.0}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "nav2_monitor.png"))
    args = ap.parse_args()
    config = load_system_config("car")
    flow = make_flow("network", config)
    grid = load_map_yaml(ROOT / "config" / "maps" / "office.yaml")
    monitor = PathMonitor(config, PathMonitorSettings(footprint_radius=0.15),
                          make_estimator("importance"), flow, 1e-4)
    monitor.use_grid(grid)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2), sharey=True)
    norm = LogNorm(1e-8, 1e-1)
    extent = [grid.origin[0], grid.origin[0] + grid.width * grid.resolution,
              grid.origin[1], grid.origin[1] + grid.height * grid.resolution]
    for ax, (name, kw) in zip(axes, PLANS):
        poses = plan_grid_path(grid, START, GOAL, **kw)
        check = monitor.check(PathInput(0, "map", poses), {})
        r, ref = check.result, check.reference
        print(f"{name}: {'SAFE' if r.safe else 'UNSAFE'}, risk {r.total_risk:.3g} (upper "
              f"{r.total_risk_upper:.3g}), {len(r.segments)} segments, {r.compute_time_s:.3f} s")
        ax.imshow(grid.occupied, origin="lower", cmap="Greys", extent=extent, vmin=0, vmax=1.3)
        pts = np.concatenate([p.reshape(-1, 2) for p, _ in
                              reachable_points(check.scenario, flow, 300, 10, 0)])
        ax.scatter(pts[:, 0], pts[:, 1], s=1, color="tab:blue", alpha=0.15, lw=0)
        ax.plot(poses[:, 0], poses[:, 1], "k:", lw=1, label="nav_msgs/Path (grid planner)")
        L = ref.steps_per_segment
        for s in r.segments:
            seg = ref.states[s.index * L:(s.index + 1) * L + 1]
            ax.plot(seg[:, 0], seg[:, 1], lw=3,
                    color=plt.cm.plasma(norm(max(s.risk_upper, 1e-8))))
        ax.set_xlim(START[0] - 1.5, GOAL[0] + 1.5)
        ax.set_ylim(START[1] - 1.0, GOAL[1] + 1.5)
        ax.set_title(f"{name}\n{'SAFE' if r.safe else 'UNSAFE'}: risk bound "
                     f"{r.total_risk_upper:.2g} (threshold 1e-4)", fontsize=10)
        ax.set_xlabel("x [m]")
        ax.set_aspect("equal")
        ax.legend(loc="upper left", fontsize=8)
    axes[0].set_ylabel("y [m]")
    sm = plt.cm.ScalarMappable(norm=norm, cmap="plasma")
    fig.colorbar(sm, ax=axes, shrink=0.8, label="segment risk, upper bound")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100, bbox_inches="tight")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
