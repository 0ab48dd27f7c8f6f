"""Wall time of the planning evaluation at 1 and 2 local worker processes,
and that both give the same report.

    OMP_NUM_THREADS=1 python benchmarks/evaluate_jobs.py [--system car] [--envs 4] [--seed 7]
        [--out benchmarks/results]

The evaluation of config/evaluation.yaml (every method, its rollouts and samples) on
``--envs`` environments of seed ``--seed`` (not a reported seed), once with ``jobs=1`` and
once with ``jobs=2``, side by side in one run; the environments are drawn in the parent
process and evaluated in spawned workers (analysis/evaluation/runner.py,
``Evaluator.run``). Prints the wall times, the speed-up and whether the two reports agree
(every figure but the times), writes evaluate_jobs.json and evaluate_jobs.png. On a 2-core
machine the speed-up is bounded by 2 and by the workers' start-up (loading the model and
building the NLP).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from density_planner_ros.analysis.evaluation import evaluate, without_times  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="car", choices=("car", "hovercraft"))
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    walls, reports = {}, {}
    for jobs in (1, 2):
        t0 = time.perf_counter()
        reports[jobs] = evaluate(args.system, seed=args.seed, jobs=jobs, envs=args.envs,
                                 progress=True)
        walls[jobs] = time.perf_counter() - t0
    same = without_times(reports[1].to_dict()) == without_times(reports[2].to_dict())
    print(f"\n{args.system}, {args.envs} environments of seed {args.seed}, "
          f"config/evaluation.yaml settings\n")
    print("| workers | wall time | speed-up |\n|---|---|---|")
    for jobs in (1, 2):
        print(f"| {jobs} | {walls[jobs]:.1f} s | {walls[1] / walls[jobs]:.2f}x |")
    print(f"\nreports identical (all but the times): {same}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "evaluate_jobs.json").write_text(json.dumps(
        {"system": args.system, "envs": args.envs, "seed": args.seed,
         "wall_time_s": walls, "speedup": walls[1] / walls[2], "identical": same}, indent=1))
    fig, ax = plt.subplots(figsize=(4.5, 3))
    ax.bar(["1 worker", "2 workers"], [walls[1], walls[2]], color=["tab:gray", "tab:blue"])
    ax.set_ylabel("wall time [s]")
    ax.set_title(f"evaluate {args.system}, {args.envs} envs: {walls[1] / walls[2]:.2f}x",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "evaluate_jobs.png", dpi=110)
    print(f"wrote {out / 'evaluate_jobs.json'} and {out / 'evaluate_jobs.png'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
