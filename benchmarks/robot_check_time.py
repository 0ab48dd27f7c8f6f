"""Default check time of a robot beside the paper car's, on the car's shipped scenarios.

    python benchmarks/robot_check_time.py [--robot rpp_diffdrive] [--flow exact] [--repeat 10]

Each scenario of config/scenarios/car_*.yaml with the default 5-sigma spread is checked
by the default estimator (importance, 1,000 samples) for the paper car (its all-steps
network) and for ``--robot`` through ``--flow`` (a robot without a trained network runs on
its exact closed loop), seeds 0..repeat-1 after one warm-up check; the table gives the
median check time of each and their ratio, and each robot's median estimate.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)

from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.model.config import load_robot  # noqa: E402
from density_planner_ros.core.risk import make_estimator  # noqa: E402
from density_planner_ros.core.world.scenario import load_scenario  # noqa: E402
from density_planner_ros.resources import share_path  # noqa: E402


def timed(file: Path, robot, flow, repeat: int) -> tuple[float, float]:
    """(median check time [s], median Eq. 3 risk) of ``repeat`` seeded default checks."""
    sc = load_scenario(file, robot=robot)
    make_estimator("importance", seed=10**6).estimate(sc, flow)        # warm-up
    runs = [make_estimator("importance", seed=s).estimate(sc, flow) for s in range(repeat)]
    if not all(r.valid for r in runs):
        raise SystemExit(f"{file.name}: {runs[0].reason}")
    return (statistics.median(r.compute_time_s for r in runs),
            statistics.median(r.total_risk for r in runs))


def check_times(robot: str, flow_kind: str, repeat: int) -> list[dict]:
    """Per default-spread car scenario: the median check time and risk of the paper car (its
    all-steps network) and of ``robot`` through ``flow_kind``."""
    car, other = load_robot("car"), load_robot(robot)
    car_flow, other_flow = make_flow("network", car), make_flow(flow_kind, other)
    rows = []
    for file in sorted(share_path("config", "scenarios").glob("car_*.yaml")):
        if load_scenario(file).uncertainty.std != car.initial_std:
            continue                                  # the default spread only
        t_car, r_car = timed(file, car, car_flow, repeat)
        t_other, r_other = timed(file, other, other_flow, repeat)
        rows.append({"scenario": file.stem, "car_s": t_car, "robot_s": t_other,
                     "ratio": t_other / t_car, "car_risk": r_car, "robot_risk": r_other})
    return rows


def table(rows: list[dict], system: str, flow_kind: str) -> str:
    """The rows of :func:`check_times` as a markdown table."""
    lines = [f"| scenario | car (network) | {system} ({flow_kind}) | ratio | car risk | "
             f"{system} risk |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['scenario']} | {1e3 * r['car_s']:.1f} ms | {1e3 * r['robot_s']:.1f} ms | "
              f"{r['ratio']:.2f} | {r['car_risk']:.2e} | {r['robot_risk']:.2e} |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="rpp_diffdrive", help="robot name or file")
    ap.add_argument("--flow", default="exact", help="the robot's flow model")
    ap.add_argument("--repeat", type=int, default=10)
    args = ap.parse_args(argv)
    rows = check_times(args.robot, args.flow, args.repeat)
    print(table(rows, load_robot(args.robot).system, args.flow))
    return 0


if __name__ == "__main__":
    sys.exit(main())
