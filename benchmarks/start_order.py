"""The closed loop with its nodes started one by one, as ``ros2 run`` by hand would: does
it converge to verified plans once all are up, without restarting anything?

    python benchmarks/start_order.py [--seeds 0 1 2 3 4] [--system car] [--max-delay 20]
        [--timeout 240] [--domain-id 161] [--out benchmarks/results]

Each seed draws an order of the four nodes (risk_estimator, reference_planner, replanner,
simulator; the lifecycle manager starts with the risk_estimator) and a delay of 0 to
``--max-delay`` s (uniform, wall clock) before each; the demo's monitor watches from the
first start (``run_demo(start_delays=...)``), on the default world of ``--system``. A run
passes when the robot reaches the goal and every plan it executed was verified (a safe
report for exactly that plan) with no node restarted. Printed per run: the order and
start times, the first verified plan after the last node started, the outcome, the
planner's infeasible runs and the directory of the run's node logs and picture; results
are merged by seed into ``start_order.json`` (so the seeds may be run one process at a
time).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)

import numpy as np  # noqa: E402

from density_planner_ros.demo.closed_loop import run_demo  # noqa: E402
from density_planner_ros.graph.processes import NODES  # noqa: E402


def schedule(seed: int, max_delay: float) -> list[tuple[str, float]]:
    """A seeded start order of the four nodes, each with its delay [s] before it."""
    rng = np.random.default_rng(seed)
    order = [NODES[i] for i in rng.permutation(len(NODES))]
    return [(name, float(rng.uniform(0.0, max_delay))) for name in order]


def run_one(seed: int, args: argparse.Namespace, out: Path) -> dict:
    plan = schedule(seed, args.max_delay)
    logs = Path(tempfile.mkdtemp(prefix=f"start_order_{args.system}_{seed}_"))
    code, s = run_demo(args.system, timeout=args.timeout, domain_id=args.domain_id,
                       png=logs / "demo.png", log_dir=logs, seed=seed, quiet=True,
                       start_delays=plan)
    started = s.get("nodes_started_s") or {}
    # the four nodes' starts (``started`` also names the lifecycle manager)
    last = max(started[n] for n in NODES) if all(n in started for n in NODES) else None
    first = s.get("time_to_first_plan_s")
    row = {"seed": seed, "system": args.system, "order": [n for n, _ in plan],
           "delays_s": [round(d, 2) for _, d in plan],
           "started_s": {k: round(v, 2) for k, v in started.items()},
           "outcome": s["outcome"], "passed": code == 0,
           "first_verified_after_last_start_s": (None if first is None or last is None
                                                 else round(first - last, 2)),
           "wall_time_s": round(s["wall_time_s"], 1), "infeasible_runs": s["infeasible_runs"],
           "executed_plans": s["executed_plans"],
           "every_executed_plan_verified": s["every_executed_plan_verified"],
           "log_dir": s.get("log_dir")}
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4],
                    help="one random start order per seed (default: 0 1 2 3 4)")
    ap.add_argument("--system", default="car", choices=("car", "hovercraft"),
                    help="robot of the default world (default: car)")
    ap.add_argument("--max-delay", type=float, default=20.0,
                    help="largest delay before a node's start [s] (default: 20)")
    ap.add_argument("--timeout", type=float, default=240.0,
                    help="a run's limit from the first start [s] (default: 240)")
    ap.add_argument("--domain-id", type=int, default=161, help="ROS_DOMAIN_ID (default: 161)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"),
                    help="directory of start_order.json (each run's picture and node logs go to a "
                         "temporary directory, printed)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "start_order.json"
    rows = {(r["system"], r["seed"]): r for r in
            (json.loads(path.read_text()) if path.exists() else [])}
    for seed in args.seeds:
        row = run_one(seed, args, out)
        rows[(row["system"], seed)] = row
        order = ", ".join(f"{n} +{d:.1f}s" for n, d in zip(row["order"], row["delays_s"]))
        print(f"seed {seed} ({order}): {row['outcome']}, "
              f"{'PASS' if row['passed'] else 'FAIL'}; first verified plan "
              f"{row['first_verified_after_last_start_s']} s after the last start, "
              f"{row['executed_plans']} executed plans, {row['infeasible_runs']} infeasible "
              f"runs, {row['wall_time_s']} s wall (logs {row['log_dir']})", flush=True)
        path.write_text(json.dumps(sorted(rows.values(), key=lambda r: (r["system"],
                                                                          r["seed"])),
                                   indent=1) + "\n")
    done = [r for r in rows.values() if r["system"] == args.system]
    print(f"{sum(r['passed'] for r in done)}/{len(done)} start orders of {args.system} "
          f"reached the goal on verified plans without a restart")
    return 0 if all(r["passed"] for r in done) else 1


if __name__ == "__main__":
    raise SystemExit(main())
