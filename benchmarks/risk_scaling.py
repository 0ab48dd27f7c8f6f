"""Cost of the default risk check against plan length and world size
(docs/figures.md, "Cost against plan length and world size").

    OMP_NUM_THREADS=1 python benchmarks/risk_scaling.py [--repeats 7] [--out benchmarks/results]

A straight car plan of N one-second segments at 1 m/s, M discs (radius 0.1-0.2 m) spread
along it with their surfaces 0.55-1.0 m beside the route: out of reach of the truncated
initial support once it has contracted, so their risk is exactly zero and a check
should cost next to nothing per (segment, obstacle) pair. One reachable disc 0.25 m
beside the route in the first second is added to every world (``+1``), so the estimator
has real work too. The default estimator (importance sampling, all-steps network, 1,000
samples), median of ``--repeats`` seeds, as a first check of the plan (the network's kept
corner pushes cleared, PlanGeometry._corner_reach) and as a repeated one, wall and CPU
time (the check's own work on a shared machine). Prints a table of time against N and M and writes
risk_scaling.json / risk_scaling.png. Then, with the stages' functions wrapped after the
timed runs (_stage_profile.py), where the milliseconds of the 16-segment worlds go.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

os.environ.setdefault("OMP_NUM_THREADS", "1")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _stage_profile import StageClock, print_profile  # noqa: E402

from density_planner_ros.core.model.config import load_system_config  # noqa: E402
from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.world.geometry import Obstacle  # noqa: E402
from density_planner_ros.core.risk import make_estimator  # noqa: E402
from density_planner_ros.core.risk.plan_geometry import clear_corner_cache  # noqa: E402
from density_planner_ros.core.risk.result import RiskResult  # noqa: E402
from density_planner_ros.core.world.scenario import build_scenario  # noqa: E402

SEGMENTS = (1, 4, 16)
OBSTACLES = (0, 10, 100)


def world(config, segments: int, obstacles: int, seed: int = 0, reachable: bool = True):
    """The plan and its discs (seeded): the far ones out of reach, and (``reachable``) one
    reachable disc."""
    rng = np.random.default_rng(seed)
    length = float(segments)                       # 1 m/s for N seconds
    # reachable: surface 0.25 m from the route
    obs = [Obstacle((0.6, -0.35), 0.1)] if reachable else []
    for _ in range(obstacles):
        r = rng.uniform(0.1, 0.2)
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        obs.append(Obstacle((rng.uniform(0.0, length + 0.5), side * (r + rng.uniform(0.55, 1.0))),
                            r))
    controls = [[1.0, 0.0]] * segments
    return build_scenario(config, [0.0, 0.0, 0.0], controls, 50, obs)


def timed(check: Callable[[], RiskResult]) -> tuple[RiskResult, float]:
    """A check's result and the CPU time [s] it took (on a shared machine the check's own
    work, without the time slices other jobs took)."""
    t0 = time.process_time()
    result = check()
    return result, time.process_time() - t0


def stage_profile(config, flow, repeats: int) -> dict[str, dict[str, float]]:
    """Print and return the median milliseconds per stage of the 16-segment worlds (the
    clock wraps the stages' functions for the rest of the process: after the timed runs)."""
    clock = StageClock()
    clock.install()
    report = {}
    for n, m, reachable in ((16, 0, True), (16, 100, True), (16, 100, False)):
        sc = world(config, n, m, reachable=reachable)
        report[f"{n} x {m} far + {int(reachable)} reachable"] = clock.profile(
            lambda s: (clear_corner_cache(flow),
                       make_estimator("importance", seed=s).estimate(sc, flow)), range(repeats))
    print_profile(report, "world")
    print(f"(first checks; median CPU time per stage over {repeats} seeds, one thread, the "
          f"clock's own cost included: they need not add up to the table's medians)")
    return report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    config = load_system_config("car")
    flow = make_flow("network", config)
    make_estimator("importance").estimate(world(config, 1, 1), flow)        # warm-up
    rows = []
    # the grid with one reachable disc, then the largest world with nothing in reach
    grid = [(n, m, True) for n in SEGMENTS for m in OBSTACLES] + [(16, 100, False)]
    for n, m, reachable in grid:
        sc = world(config, n, m, reachable=reachable)
        first, repeated = [], []
        for s in range(args.repeats):
            first.append(timed(lambda: (clear_corner_cache(flow),
                                        make_estimator("importance", seed=s).estimate(sc, flow))[1]))
            repeated.append(timed(lambda: make_estimator("importance", seed=s).estimate(sc, flow)))
        if not all(r.valid for r, _ in first + repeated):
            raise SystemExit(f"invalid estimate: {first[0][0].reason}")
        if any(a.total_risk != b.total_risk for (a, _), (b, _) in zip(first, repeated)):
            raise SystemExit("a repeated check differs from the first")
        rows.append({"segments": n, "far_obstacles": m, "reachable_obstacles": int(reachable),
                     "median_time_s": statistics.median(r.compute_time_s for r, _ in first),
                     "median_cpu_s": statistics.median(c for _, c in first),
                     "median_repeated_s": statistics.median(r.compute_time_s
                                                            for r, _ in repeated),
                     "median_repeated_cpu_s": statistics.median(c for _, c in repeated),
                     "median_risk": statistics.median(r.total_risk for r, _ in first)})
    print("| segments | far obstacles | reachable obstacles | median time [ms] | median CPU "
          "time [ms] | repeated: median time [ms] | repeated: median CPU time [ms] | "
          "median risk |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['segments']} | {r['far_obstacles']} | {r['reachable_obstacles']} | "
              f"{1e3 * r['median_time_s']:.1f} | {1e3 * r['median_cpu_s']:.1f} | "
              f"{1e3 * r['median_repeated_s']:.1f} | {1e3 * r['median_repeated_cpu_s']:.1f} | "
              f"{r['median_risk']:.2e} |")
    print("(first check: the network's kept corner pushes cleared before each; repeated: the "
          "same plan checked again, its corners' look-ahead kept)")
    profile = stage_profile(config, flow, args.repeats)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "risk_scaling.json").write_text(json.dumps({"rows": rows, "profile_ms": profile},
                                                      indent=2) + "\n")
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for m in OBSTACLES:
        sel = [r for r in rows if r["far_obstacles"] == m and r["reachable_obstacles"]]
        ax.plot([r["segments"] for r in sel], [1e3 * r["median_time_s"] for r in sel], "o-",
                label=f"{m} far obstacles + 1 reachable")
    none = [r for r in rows if not r["reachable_obstacles"]]
    ax.plot([r["segments"] for r in none], [1e3 * r["median_time_s"] for r in none], "k*",
            ms=10, label="100 far obstacles, none reachable")
    ax.axhline(25, color="k", ls="--", lw=0.8)
    ax.set_ylim(0, max(60.0, 1.15e3 * max(r["median_time_s"] for r in rows)))
    ax.text(1, 26, "target 25 ms (16 segments x 100 far, none in reach)", fontsize=7)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("segments")
    ax.set_ylabel("median time of a first check [ms]")
    ax.set_title("default risk check: cost vs plan length and world size")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "risk_scaling.png", dpi=120)
    print(f"wrote {out / 'risk_scaling.json'} and {out / 'risk_scaling.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
