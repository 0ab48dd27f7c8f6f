"""Checks of a car whose start spread is wider than the network's training box holds:
the default estimator (importance sampling, all-steps network, the samples outside the
box followed on the closed loop) against true-system Monte Carlo.

    python benchmarks/wide_uncertainty.py [--seeds 20] [--rollouts 2000000] [--out DIR]

Scenarios: config/scenarios/car_amcl_wide.yaml (initial std 0.15 m, 0.15 m, 0.08 rad)
and car_amcl_widest.yaml (0.3 m, 0.3 m, 0.15 rad, the car's max_initial_std). For each:
the truth (``--rollouts`` true-system rollouts, its 95 % interval from the standard
error), then the estimate at 1,000 samples for seeds 0..seeds-1: the mean and range of
estimate / truth, how many upper bounds cover the truth's point value, the samples
followed on the closed loop, the median check time. A markdown table is printed and a
JSON file written.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)

from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.risk import make_estimator  # noqa: E402
from density_planner_ros.core.risk.ground_truth import ground_truth  # noqa: E402
from density_planner_ros.core.risk.result import clopper_pearson  # noqa: E402
from density_planner_ros.core.world.scenario import load_scenario  # noqa: E402
from density_planner_ros.resources import share_path  # noqa: E402

SCENARIOS = ("car_amcl_wide", "car_amcl_widest")


def run(name: str, seeds: int, rollouts: int) -> dict:
    file = share_path("config", "scenarios", f"{name}.yaml")
    sc = load_scenario(file)
    truth = ground_truth(load_scenario(file, horizon=10**6), rollouts, seed=7)
    flow = make_flow("network", sc.config)
    rows = [make_estimator("importance", samples=1000, seed=s).estimate(sc, flow)
            for s in range(seeds)]
    p = truth.total_risk
    ratios = [r.total_risk / p for r in rows]
    covered = sum(r.total_risk_upper >= p for r in rows)
    return {"scenario": name, "initial_std": list(sc.uncertainty.std),
            "truth": p, "truth_se": truth.standard_error(), "rollouts": truth.rollouts,
            "valid": all(r.valid for r in rows), "mean_ratio": statistics.fmean(ratios),
            "min_ratio": min(ratios), "max_ratio": max(ratios),
            "upper_ratio_median": statistics.median(r.total_risk_upper / p for r in rows),
            "covered": covered, "seeds": seeds,
            "coverage_interval": list(clopper_pearson(covered, seeds, 0.95)),
            "closed_loop_samples_median": statistics.median(r.closed_loop_samples for r in rows),
            "samples_used_median": statistics.median(r.samples_used for r in rows),
            "time_s_median": statistics.median(r.compute_time_s for r in rows)}


def table(results: list[dict]) -> str:
    lines = ["| scenario | initial std | truth (95 % CI) | estimate / truth: mean (range) | "
             "upper bound / truth (median) | bounds covering truth | followed on the closed "
             "loop (median of samples) | check time (median) |", "|---" * 8 + "|"]
    for r in results:
        lo, hi = r["truth"] - 1.96 * r["truth_se"], r["truth"] + 1.96 * r["truth_se"]
        lines.append(
            f"| {r['scenario']} | {r['initial_std']} | {r['truth']:.2e} ({lo:.2e} .. "
            f"{hi:.2e}, {r['rollouts']:,} rollouts) | {r['mean_ratio']:.2f} "
            f"({r['min_ratio']:.2f} .. {r['max_ratio']:.2f}) | {r['upper_ratio_median']:.2f} | "
            f"{r['covered']}/{r['seeds']} | {r['closed_loop_samples_median']:.0f} of "
            f"{r['samples_used_median']:.0f} | {1e3 * r['time_s_median']:.0f} ms |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--rollouts", type=int, default=2_000_000)
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    results = [run(name, args.seeds, args.rollouts) for name in SCENARIOS]
    print(table(results))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "wide_uncertainty.json").write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
