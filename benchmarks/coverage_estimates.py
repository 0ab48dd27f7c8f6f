"""The default estimator's figures on every coverage case and seed, as exact JSON, and the
comparison of two such files: whether a change to the check's arithmetic left its
estimates the same (then the coverage tables of docs/figures.md stand without re-running
their ground truth).

    OMP_NUM_THREADS=1 python benchmarks/coverage_estimates.py --out before.json   # one tree
    OMP_NUM_THREADS=1 python benchmarks/coverage_estimates.py --out after.json    # the other
    python benchmarks/coverage_estimates.py --compare before.json after.json

Cases: benchmarks/cases/*.yaml (seeds 0..--seeds-1) and benchmarks/cases/grid/*.yaml
(a third as many seeds), importance sampling through the shipped network, 1,000 samples;
per estimate: total risk, its upper bound, the collision probability, the samples used and
re-simulated. JSON writes floats by ``repr``, which reads back to the same bits.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)
from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.risk import make_estimator  # noqa: E402
from density_planner_ros.core.world.scenario import load_scenario  # noqa: E402

CASES = Path(__file__).resolve().parent / "cases"


def record(seeds: int) -> dict[str, list[list[float]]]:
    """Every case's figures per seed, keyed by the case's path under benchmarks/."""
    flows: dict[str, object] = {}
    out = {}
    for file in sorted(CASES.glob("*.yaml")) + sorted((CASES / "grid").glob("*.yaml")):
        sc = load_scenario(file)
        flow = flows.setdefault(sc.config.system, make_flow("network", sc.config))
        n = seeds if file.parent.name != "grid" else max(1, seeds // 3)
        rows = []
        for s in range(n):
            r = make_estimator("importance", seed=s).estimate(sc, flow)
            rows.append([r.total_risk, r.total_risk_upper, r.collision_probability,
                         r.samples_used, r.resimulated])
        out[str(file.relative_to(CASES.parent))] = rows
        print(f"{file.name}: {len(rows)} seeds", file=sys.stderr)
    return out


def compare(a_path: Path, b_path: Path) -> int:
    """Print every estimate that differs and the count of identical ones; 1 if any differ."""
    a, b = (json.loads(p.read_text()) for p in (a_path, b_path))
    if a.keys() != b.keys():
        print(f"different cases: {sorted(set(a) ^ set(b))}")
        return 1
    fields = ("total_risk", "total_risk_upper", "collision_probability", "samples_used",
              "resimulated")
    same = total = 0
    for case in a:
        for seed, (x, y) in enumerate(zip(a[case], b[case])):
            total += 1
            same += x == y
            if x != y:
                diff = ", ".join(f"{f} {u!r} -> {v!r}" for f, u, v in zip(fields, x, y)
                                 if u != v)
                print(f"{case} seed {seed}: {diff}")
    print(f"identical: {same} of {total} estimates over {len(a)} cases")
    return 0 if same == total else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="write the figures here")
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"))
    args = ap.parse_args()
    if args.compare:
        return compare(*args.compare)
    if args.out is None:
        ap.error("--out or --compare is needed")
    args.out.write_text(json.dumps(record(args.seeds)))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
