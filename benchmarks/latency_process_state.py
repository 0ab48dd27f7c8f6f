"""How much of the default check's time in risk_latency.py is the process it runs in.

    OMP_NUM_THREADS=1 python benchmarks/latency_process_state.py [--seeds 12]

The car segment of benchmarks/risk_latency.py, importance at 1,000 samples, each
configuration in a fresh child process: alone; taking turns with barycentric in the same
process; taking turns with barycentric and Monte Carlo (risk_latency.py's order, in one
process as its design before 382d5f2 ran them); the same with glibc's dynamic
mmap and trim thresholds fixed (``MALLOC_MMAP_THRESHOLD_=33554432
MALLOC_TRIM_THRESHOLD_=268435456``); and 512,000 samples alone (car and hovercraft, 3 seeds).
Prints the median times and the speed-up over barycentric where it ran.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
CHILD = r"""
import json, statistics, sys
sys.path.insert(0, {here!r})
import _common
from risk_latency import one_segment, METHODS
from density_planner_ros.core.density.flow import make_flow
from density_planner_ros.core.risk import make_estimator
def run(sc, flows, est, flow, samples, seeds):
    return [make_estimator(est, samples=samples, seed=s).estimate(sc, flows[flow]) for s in seeds]
system, methods, seeds, samples = {system!r}, {methods!r}, {seeds}, {samples}
sc = one_segment(system)
flows = {{f: make_flow(f, sc.config) for f in ("network", "paper-network")}}
for f in flows.values():
    make_estimator("monte_carlo", samples=100).estimate(sc, f)
run(sc, flows, "importance", "network", 1000, [99])
by = {{m: [] for m in methods}}
for s in range(seeds):
    for label, est, flow in METHODS:
        if est in methods:
            by[est] += [r.compute_time_s for r in run(sc, flows, est, flow, samples, [s])]
print(json.dumps({{m: statistics.median(t) for m, t in by.items()}}))
"""
MALLOC = {"MALLOC_MMAP_THRESHOLD_": "33554432", "MALLOC_TRIM_THRESHOLD_": "268435456"}


def child(system: str, methods: list[str], seeds: int, samples: int = 1000,
          env: dict | None = None) -> dict:
    code = CHILD.format(here=str(HERE), system=system, methods=methods, seeds=seeds,
                        samples=samples)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, **(env or {})}, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12)
    args = ap.parse_args()
    rows = [("alone", ["importance"], None),
            ("with barycentric", ["barycentric", "importance"], None),
            ("with barycentric and monte_carlo", ["barycentric", "importance", "monte_carlo"],
             None),
            ("the same, malloc thresholds fixed",
             ["barycentric", "importance", "monte_carlo"], MALLOC)]
    print("| car, importance 1,000 samples | median time | barycentric | speed-up |\n"
          "|---|---|---|---|")
    for label, methods, env in rows:
        r = child("car", methods, args.seeds, env=env)
        bary = r.get("barycentric")
        print(f"| {label} | {1e3 * r['importance']:.1f} ms | "
              + (f"{1e3 * bary:.0f} ms | {bary / r['importance']:.0f}x |" if bary else "- | - |"),
              flush=True)
    for system in ("car", "hovercraft"):
        r = child(system, ["importance"], 3, samples=512_000)
        print(f"| {system}, importance 512,000 samples, alone | {r['importance']:.2f} s | | |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
