"""The paper's Fig. 5 for the car: estimated collision probability versus sample count.

    python benchmarks/prob_vs_samples.py [--scenario config/scenarios/car_rare.yaml]
        [--max-samples 512000] [--joint-max-samples 4000] [--truth-rollouts 10000000]
        [--out benchmarks/results] [--only importance]

Barycentric (the paper's, over the pushed errors), barycentric over the joint (error,
disturbance) samples, nearest-neighbour and Monte Carlo through the learned network, for
500 ... 512,000 initial samples (the joint variant, a Delaunay triangulation in 5
dimensions, up to ``--joint-max-samples``), against ground truth from >= 10^7
true-system rollouts on a scenario whose truth is about 5e-5. Prints a table with the
estimates, their one-sided 95 % upper bounds and compute times, and writes a PNG like
Fig. 5 with the bounds as error bars and the truth's 95 % interval as a band. The claim
checked: a non-trivial estimate from 500 samples where Monte Carlo needs about 64,000.
``--only`` re-runs the named estimators and keeps the others' rows from the JSON of an
earlier run with the same scenario, sample counts and ground truth (the barycentric
column alone takes over 20 minutes); the table says which columns were kept.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tqdm import tqdm  # noqa: E402

from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.risk.ground_truth import ground_truth  # noqa: E402
from density_planner_ros.core.risk import make_estimator  # noqa: E402
from density_planner_ros.core.world.scenario import load_scenario  # noqa: E402
from density_planner_ros.resources import share_path  # noqa: E402

#: the paper's three through the paper's network, and the fast default through the all-steps one
ESTIMATORS = {"barycentric": "paper-network", "barycentric_joint": "paper-network",
              "nearest": "paper-network", "monte_carlo": "paper-network",
              "importance": "network"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(share_path("config", "scenarios", "car_rare.yaml")))
    ap.add_argument("--max-samples", type=int, default=512_000)
    ap.add_argument("--joint-max-samples", type=int, default=4000,
                    help="largest sample count of barycentric_joint (110 s at 1000, 520 s at "
                         "4000 on one core)")
    ap.add_argument("--truth-rollouts", type=int, default=10_000_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--only", nargs="+", choices=sorted(ESTIMATORS), default=None,
                    help="re-run only these; the rest come from the earlier JSON in --out")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sc = load_scenario(args.scenario)
    t0 = time.perf_counter()
    gt = ground_truth(sc, args.truth_rollouts, seed=777, progress=sys.stderr.isatty())
    print(f"ground truth {gt.total_risk:.3e} +- {gt.standard_error():.1e} from {gt.rollouts:.0e} "
          f"true-system rollouts ({time.perf_counter() - t0:.0f} s)")
    flows = {f: make_flow(f, sc.config) for f in set(ESTIMATORS.values())}
    counts = [500 * 2**k for k in range(11) if 500 * 2**k <= args.max_samples]
    runs = {e: [n for n in counts if e != "barycentric_joint" or n <= args.joint_max_samples]
            for e in ESTIMATORS}
    results: dict[str, list[dict]] = {e: [] for e in ESTIMATORS}
    kept: list[str] = []
    if args.only:
        earlier = json.loads((out / "prob_vs_samples.json").read_text())
        if (earlier["truth"], earlier["truth_rollouts"]) != (gt.total_risk, gt.rollouts) or \
                Path(earlier["scenario"]).name != Path(args.scenario).name:
            raise SystemExit("the earlier run used another scenario or ground truth; run all")
        kept = [e for e in ESTIMATORS if e not in args.only]
        for e in kept:
            results[e] = earlier["results"][e]
            if [r["samples"] for r in results[e]] != runs[e]:
                raise SystemExit(f"the earlier {e} rows have other sample counts; run all")
    for n in tqdm(counts, desc="sample counts"):
        for name in (e for e in ESTIMATORS if e not in kept and n in runs[e]):
            r = make_estimator(name, samples=n, seed=args.seed).estimate(sc, flows[ESTIMATORS[name]])
            results[name].append({"samples": n, "estimate": r.total_risk, "valid": r.valid,
                                  "upper": r.total_risk_upper, "std_error": r.std_error,
                                  "time_s": r.compute_time_s})
    print("\n| samples | " + " | ".join(f"{e} [upper] (time)" for e in ESTIMATORS) + " |")
    print("|---|" + "---|" * len(ESTIMATORS))
    for n in counts:
        cells = []
        for e in ESTIMATORS:
            row = next((r for r in results[e] if r["samples"] == n), None)
            cells.append("-" if row is None else
                         f"{row['estimate']:.2e} [{row.get('upper', float('nan')):.1e}] "
                         f"({row['time_s']:.2f} s)")
        print(f"| {n} | " + " | ".join(cells) + " |")
    print(f"| truth | {gt.total_risk:.2e} +- {1.96 * gt.standard_error():.1e} (95 %, "
          f"{gt.rollouts:.0e} rollouts) |")
    if kept:
        print(f"(kept from the earlier run: {', '.join(kept)})")
    first_mc = next((r["samples"] for r in results["monte_carlo"] if r["estimate"] > 0), None)
    print(f"\nbarycentric at 500 samples: {results['barycentric'][0]['estimate']:.2e} "
          f"({results['barycentric'][0]['estimate'] / gt.total_risk:.2f}x truth); "
          f"Monte Carlo first non-zero at {first_mc} samples")
    (out / "prob_vs_samples.json").write_text(json.dumps(
        {"scenario": args.scenario, "truth": gt.total_risk, "truth_rollouts": gt.rollouts,
         "truth_se": gt.standard_error(), "results": results}, indent=2))
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    for k, (name, marker) in enumerate(zip(ESTIMATORS, "oxsd^")):
        rows = results[name]
        # side by side a little in x, so the bars of estimators at one count stay apart
        xs = [r["samples"] * 1.06 ** (k - 2) for r in rows]
        ys = [max(r["estimate"], 1e-7) for r in rows]
        up = [max(r.get("upper", r["estimate"]), 1e-7) - y for r, y in zip(rows, ys)]
        ax.errorbar(xs, ys, yerr=[[0.0] * len(ys), up], marker=marker, capsize=2,
                    label=f"{name} (bar: 95 % upper bound)" if k == 0 else name)
    half = 1.96 * gt.standard_error()
    ax.axhspan(gt.total_risk - half, gt.total_risk + half, color="k", alpha=0.12)
    ax.axhline(gt.total_risk, color="k", ls="--",
               label=f"truth, 95 % band ({gt.rollouts:.0e} rollouts)")
    ax.axvline(40_000, color="grey", ls=":", label="training set size")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(1e-7 * 0.8, None)
    ax.set_xlabel("initial samples")
    ax.set_ylabel("collision risk (sum of P_t), 1e-7 = zero")
    ax.set_title("Car: estimate vs sample count (cf. paper Fig. 5)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "prob_vs_samples.png", dpi=120)
    print(f"wrote {out / 'prob_vs_samples.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
