"""Risk of every scenario in config/scenarios: estimators at 1,000 samples vs ground truth.

    python benchmarks/scenario_table.py [--seeds 5] [--out benchmarks/results]

Ground truth: true-system Monte Carlo with >= 200 / p rollouts (at least 10^6) and a
standard error of at most 5 % (at most 2 * 10^7 rollouts).
Each estimator runs with 1,000 initial samples and several seeds: the fast default
(importance sampling, all-steps network), the paper's barycentric and nearest-neighbour
estimators (the paper's network), Monte Carlo through the network, and barycentric on
the exact closed loop (its own error without the network's). The table shows the
median estimate, its ratio to truth and the range over seeds. Writes a JSON file and
a PNG of the ratios next to the printed markdown table.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)
from density_planner_ros.analysis.benchmarking import sized_ground_truth  # noqa: E402
from tqdm import tqdm  # noqa: E402

from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.risk import make_estimator  # noqa: E402
from density_planner_ros.core.world.scenario import load_scenario  # noqa: E402
from density_planner_ros.resources import share_path  # noqa: E402

METHODS = [("importance", "network"), ("barycentric", "paper-network"),
           ("nearest", "paper-network"), ("monte_carlo", "network"), ("barycentric", "exact")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = sorted(share_path("config", "scenarios").glob("*.yaml"))
    flows: dict = {}
    rows = []
    for f in tqdm(files, desc="scenarios", unit="scenario"):
        sc = load_scenario(f)
        gt = sized_ground_truth(sc, seed=2026, rel_se=0.05)
        for flow in {f for _, f in METHODS}:
            if (sc.system, flow) not in flows:
                flows[(sc.system, flow)] = make_flow(flow, sc.config)
        row = {"scenario": f.stem, "system": sc.system, "segments": sc.segments,
               "obstacles": len(sc.obstacles), "truth": gt.total_risk,
               "truth_rollouts": gt.rollouts, "truth_se": gt.standard_error(), "methods": {}}
        for name, flow in METHODS:
            est = [make_estimator(name, samples=args.samples, seed=s).estimate(
                sc, flows[(sc.system, flow)]) for s in range(args.seeds)]
            vals = [e.total_risk for e in est]
            row["methods"][f"{name}/{flow}"] = {
                "median": statistics.median(vals), "min": min(vals), "max": max(vals),
                "valid": all(e.valid for e in est),
                "median_time_s": statistics.median(e.compute_time_s for e in est)}
        rows.append(row)
    (out / "scenario_table.json").write_text(json.dumps(rows, indent=2))

    def ratio(v: float, t: float) -> str:
        return "exact 0" if v == 0 and t == 0 else ("inf" if t == 0 else f"{v / t:.2f}x")

    head = "| scenario | truth (rollouts) | " + " | ".join(f"{m}/{f}" for m, f in METHODS) + " |"
    print(head)
    print("|" + "---|" * (2 + len(METHODS)))
    for r in rows:
        cells = []
        for m, f in METHODS:
            s = r["methods"][f"{m}/{f}"]
            if not s["valid"]:        # e.g. a stepwise estimator on a support wider than the box
                cells.append("refused")
                continue
            cells.append(f"{s['median']:.2e} ({ratio(s['median'], r['truth'])}; "
                         f"{s['min']:.1e}..{s['max']:.1e}; {s['median_time_s']:.2f} s)")
        print(f"| {r['scenario']} | {r['truth']:.2e} ({r['truth_rollouts']:.0e}) | "
              + " | ".join(cells) + " |")

    fig, ax = plt.subplots(figsize=(9, 4))
    nz = [r for r in rows if r["truth"] > 0]
    width = 0.8 / len(METHODS)
    for k, (m, f) in enumerate(METHODS):
        ax.bar([i + k * width for i in range(len(nz))],
               [r["methods"][f"{m}/{f}"]["median"] / r["truth"]
                if r["methods"][f"{m}/{f}"]["valid"] else 0.0 for r in nz], width,
               label=f"{m}/{f}")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhspan(0.5, 2.0, color="g", alpha=0.1, label="within 2x")
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(nz))], [r["scenario"] for r in nz],
                  rotation=20, ha="right")
    ax.set_ylabel("estimate / ground truth (median over seeds)")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "scenario_table.png", dpi=120)
    print(f"wrote {out / 'scenario_table.json'} and {out / 'scenario_table.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
