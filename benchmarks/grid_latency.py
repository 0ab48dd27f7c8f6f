"""Latency of the path monitor's check of a nav_msgs/Path on an occupancy grid (target:
a 10 m path on a 0.05 m grid of 400 x 400 cells in <= 50 ms median on one core at the
default settings).

    OMP_NUM_THREADS=1 python benchmarks/grid_latency.py [--repeats 15] [--out benchmarks/results]

The grids: the shipped office map (config/maps/office.yaml: 400 x 400 cells at 0.05 m),
and maps like nav2_bringup's depot (0.05 m) and warehouse (1006 x 1674 cells at 0.03 m),
made procedurally by _nav2_like_maps.py, with 6 m routes (12 one-second segments) 0.6 m
beside a wall or down the middle of an aisle between shelves; a 0.15 m footprint. The paths come from the project's grid planner
(core/planning/grid_planner.py, clearance 0.35 m) between rooms, through doorways and along the
corridor, 9-11 m long; each is checked as the path_monitor node checks it
(:meth:`PathMonitor.check`: the path into the car's reference by the default speed
profile, then the default estimator -- importance, 1,000 samples, adaptive up to 8,000 --
on the shipped network against the grid), timed per call after one warm-up. The
estimator's prefix cache is not used by the monitor; each repeat uses its own estimator
seed, as a first check of the path (the network's kept corner pushes cleared,
PlanGeometry._corner_reach) and as a repeated one (``repeated``: the corners' look-ahead
kept from the first); CPU time is the first check's own work on a shared machine. Parts, timed in the same calls: the reference
(``reference_from_path``) and the estimate. Prints a table (median, quartiles per path)
and writes grid_latency.json and grid_latency.png (per-path medians with quartiles).
Then, with the stages' functions wrapped after the timed runs (_stage_profile.py), where
the milliseconds of each route's check go.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)
import _nav2_like_maps as nav2_like  # noqa: E402
from _stage_profile import StageClock, print_profile  # noqa: E402

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from density_planner_ros.core.model.config import load_system_config  # noqa: E402
from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.planning.grid_planner import plan_grid_path  # noqa: E402
from density_planner_ros.core.world.occupancy import load_map_yaml  # noqa: E402
from density_planner_ros.core.executive.path_monitor import (PathInput, PathMonitor,  # noqa: E402
                                                   PathMonitorSettings)
from density_planner_ros.core.world.path_reference import reference_from_path  # noqa: E402
from density_planner_ros.core.risk import make_estimator  # noqa: E402
from density_planner_ros.core.risk.plan_geometry import clear_corner_cache  # noqa: E402
from density_planner_ros.resources import share_path  # noqa: E402

#: (name, start, goal) on the office map
ROUTES = (("room to corridor", (5.0, 4.5), (11.0, 9.0)),
          ("along the corridor", (0.5, 9.0), (10.5, 9.2)),
          ("room to room", (2.5, 5.5), (3.0, 13.0)),
          ("corridor to room", (8.0, 9.0), (16.5, 3.0)))
#: 6 m routes (12 one-second segments at 0.5 m/s) beside walls on the Nav2-like maps
#: (_nav2_like_maps.py): 0.6 m from a wall (the middle of a warehouse aisle), within reach
#: of the initial spread
NAV2_ROUTES = {"depot": (("along a room's wall", (1.0, 13.4), (7.0, 13.4)),
                         ("along the outer wall, room 2", (21.5, 0.8), (27.5, 0.8))),
               "warehouse": (("down aisle 1", (3.6, 5.0), (3.6, 11.0)),
                             ("down aisle 3", (8.0, 30.0), (8.0, 36.0)))}
TARGET_S = 0.050


def stage_profile(config, flow, settings, maps, paths, repeats: int
                  ) -> dict[str, dict[str, float]]:
    """Print and return the median milliseconds per stage of each route's estimate (the
    clock wraps the stages' functions for the rest of the process: after the timed runs)."""
    clock = StageClock()
    clock.install()
    report = {}
    for (map_name, name), poses in paths.items():
        def check(seed: int):
            monitor = PathMonitor(config, settings, make_estimator("importance", seed=seed),
                                  flow, 1e-4)
            monitor.use_grid(maps[map_name])
            return monitor.check(PathInput(seed, "map", poses), {})
        check(0)                                             # warm-up
        report[f"{map_name}: {name}"] = clock.profile(
            lambda seed: (clear_corner_cache(flow), check(seed))[1], range(1, repeats + 1))
    print_profile(report, "route (the monitor's check)")
    print(f"(first checks; median CPU time per stage over {repeats} seeds, one thread, the "
          f"clock's own cost included: they need not add up to the table's medians)")
    return report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    config = load_system_config("car")
    flow = make_flow("network", config)
    maps = {"office": load_map_yaml(share_path("config", "maps", "office.yaml")),
            "depot": nav2_like.depot(), "warehouse": nav2_like.warehouse()}
    settings = PathMonitorSettings(footprint_radius=0.15)
    rows = []
    routes = [("office", *r) for r in ROUTES] + [(m, *r) for m, rs in NAV2_ROUTES.items()
                                                 for r in rs]
    paths = {}
    for map_name, name, start, goal in routes:
        grid = maps[map_name]
        poses = paths[map_name, name] = plan_grid_path(grid, start, goal, 0.35)
        length = float(np.sum(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)))
        total, cpu, again, ref_t, est_t, risks = [], [], [], [], [], []
        for k in range(args.repeats + 1):
            for first in (True, False):
                if first:
                    clear_corner_cache(flow)
                monitor = PathMonitor(config, settings, make_estimator("importance", seed=k),
                                      flow, 1e-4)
                monitor.use_grid(grid)
                t0, c0 = time.perf_counter(), time.process_time()
                check = monitor.check(PathInput(k, "map", poses), {})
                t1, c1 = time.perf_counter(), time.process_time()
                if not check.result.valid:
                    raise SystemExit(f"{name}: invalid check: {check.result.reason}")
                if k == 0:
                    continue                                     # warm-up
                if not first:
                    again.append(t1 - t0)
                    continue
                reference_from_path(config, poses, None, settings.speed,
                                    steps_per_segment=config.horizon)
                ref_t.append(time.perf_counter() - t1)
                total.append(t1 - t0)
                cpu.append(c1 - c0)
                est_t.append(check.result.compute_time_s)
                risks.append(check.result.total_risk_upper)
        q = np.percentile(total, [25, 50, 75])
        rows.append({"map": map_name, "cells": list(grid.occupied.shape),
                     "resolution_m": grid.resolution,
                     "route": name, "length_m": length, "poses": int(poses.shape[0]),
                     "segments": int(check.reference.controls.shape[0]),
                     "median_s": float(q[1]), "q25_s": float(q[0]), "q75_s": float(q[2]),
                     "cpu_median_s": statistics.median(cpu),
                     "repeated_median_s": statistics.median(again),
                     "reference_median_s": statistics.median(ref_t),
                     "estimate_median_s": statistics.median(est_t),
                     "samples_used_last": int(check.result.samples_used),
                     "risk_upper_median": statistics.median(risks)})
    print(f"path monitor check, footprint 0.15 m, importance 1000 samples, network flow, "
          f"{args.repeats} repeats, one core (first checks: the network's kept corner pushes "
          f"cleared before each; repeated: the same path checked again)\n")
    print("| map | route | length | segments | median | quartiles | CPU time | repeated | "
          "reference | estimate | risk upper |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        cells = "x".join(str(c) for c in r["cells"][::-1])
        print(f"| {r['map']} ({cells} at {r['resolution_m']:g} m) | {r['route']} | "
              f"{r['length_m']:.1f} m | {r['segments']} | "
              f"{1e3 * r['median_s']:.0f} ms | {1e3 * r['q25_s']:.0f}-{1e3 * r['q75_s']:.0f} | "
              f"{1e3 * r['cpu_median_s']:.0f} ms | {1e3 * r['repeated_median_s']:.0f} ms | "
              f"{1e3 * r['reference_median_s']:.0f} ms | {1e3 * r['estimate_median_s']:.0f} ms | "
              f"{r['risk_upper_median']:.2g} |")
    overall = statistics.median(r["median_s"] for r in rows if r["map"] == "office")
    again = statistics.median(r["repeated_median_s"] for r in rows if r["map"] == "office")
    print(f"\nmedian over the office routes {1e3 * overall:.0f} ms, repeated {1e3 * again:.0f} "
          f"ms (target {1e3 * TARGET_S:.0f} ms): {'met' if overall <= TARGET_S else 'MISSED'}")
    for m in NAV2_ROUTES:
        worst = max(r["median_s"] for r in rows if r["map"] == m)
        worst_again = max(r["repeated_median_s"] for r in rows if r["map"] == m)
        print(f"{m}: the slower route's median {1e3 * worst:.0f} ms, repeated "
              f"{1e3 * worst_again:.0f} ms (target {1e3 * TARGET_S:.0f} ms): "
              f"{'met' if worst <= TARGET_S else 'MISSED'}")
    profile = stage_profile(config, flow, settings, maps, paths, min(args.repeats, 5))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "grid_latency.json").write_text(json.dumps(
        {"repeats": args.repeats, "target_s": TARGET_S, "median_over_routes_s": overall,
         "routes": rows, "profile_ms": profile}, indent=1))
    fig, ax = plt.subplots(figsize=(7.5, 0.5 * len(rows) + 1.2))
    y = np.arange(len(rows))
    med = np.array([r["median_s"] for r in rows]) * 1e3
    err = np.array([[r["median_s"] - r["q25_s"], r["q75_s"] - r["median_s"]] for r in rows]).T
    ax.barh(y, med, xerr=err * 1e3, color="tab:blue", alpha=0.8)
    ax.axvline(1e3 * TARGET_S, color="tab:red", ls="--", label="target 50 ms")
    ax.set_yticks(y, [f"{r['map']}: {r['route']} ({r['length_m']:.0f} m)" for r in rows])
    ax.set_xlabel("check latency [ms] (median, quartiles)")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "grid_latency.png", dpi=110)
    print(f"wrote {out / 'grid_latency.json'} and {out / 'grid_latency.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
