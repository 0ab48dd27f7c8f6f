"""How fast the demo runs in simulated time: ``density-planner demo`` at ``rate`` 1 and 4,
recorded, and over the execution (first ``executing`` event to ``goal_reached``) the
simulated seconds (the events' stamps) per wall second (their log times), and the slope
of /odom's stamps over its log times from a third of the way in.

    python benchmarks/sim_time_rate.py [--rates 1 4] [--repeats 1] [--domain-id D]
        [--out benchmarks/results]

At rate 4 every simulated second should cost a quarter of the wall time it costs at rate 1
(the simulator's pacing, ``core.executive.simulator.StepClock``, owes exactly that: its
arithmetic is tested in test/test_simulator_executive.py). What a machine achieves is a
measurement, not a test: on a loaded machine the nodes fall behind at rate 4 first. Prints
the table, the ratio of wall time per simulated second against rate 1's, and writes
``sim_time_rate.json``; the exit code is 1 when a rate is off by more than 15 % (20 % for
the ratio and the slope), the bands the integration test used to assert.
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

from density_planner_ros.bag.reader import BagReader  # noqa: E402
from density_planner_ros.demo.closed_loop import run_demo  # noqa: E402
from density_planner_ros.graph.processes import default_domain_id  # noqa: E402

RATE_BAND, RATIO_BAND = 0.15, 0.20


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def measure(bag: Path) -> dict[str, float]:
    """Simulated and wall seconds of the execution, and /odom's stamp-over-log-time slope."""
    from density_planner_msgs.msg import SimEvent
    reader = BagReader(bag)
    events = [(raw.log_time, msg) for raw, msg in reader.decoded(["/sim_events"])]
    first = next((t, m) for t, m in events if m.event == SimEvent.EXECUTING)
    goal = next((t, m) for t, m in events if m.event == SimEvent.GOAL_REACHED)
    odom = [(raw.log_time, _ns(msg.header.stamp)) for raw, msg in reader.decoded(["/odom"])]
    (t0, s0), (t1, s1) = odom[len(odom) // 3], odom[-1]
    return {"sim_s": (_ns(goal[1].header.stamp) - _ns(first[1].header.stamp)) * 1e-9,
            "wall_s": (goal[0] - first[0]) * 1e-9, "odom_slope": (s1 - s0) / (t1 - t0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[1.0, 4.0])
    ap.add_argument("--repeats", type=int, default=1, help="demo runs per rate")
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS domain (default: the demo's, from ROS_DOMAIN_ID or the pid)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    args = ap.parse_args(argv)
    domain = default_domain_id() if args.domain_id is None else args.domain_id
    rows = []
    with tempfile.TemporaryDirectory(prefix="sim_time_rate_") as tmp:
        for rate in args.rates:
            for k in range(args.repeats):
                run = Path(tmp) / f"rate{rate:g}_{k}"
                bag = run.with_suffix(".mcap")
                code, summary = run_demo("car", domain_id=domain, rate=rate, bag=bag,
                                         quiet=True, png=run.with_suffix(".png"),
                                         log_dir=run, timeout=180.0)
                if code != 0 or not summary["goal_reached"]:
                    print(f"rate {rate:g}: the demo did not reach the goal (exit {code}, "
                          f"{summary.get('outcome')})")
                    return 1
                m = measure(bag)
                rows.append({"rate": rate, "run": k, **m,
                             "sim_per_wall": m["sim_s"] / m["wall_s"]})
    ok = True
    print(f"{'rate':>5} {'run':>3} {'simulated s':>11} {'wall s':>7} {'sim/wall':>8} "
          f"{'odom slope':>10}")
    for r in rows:
        good = abs(r["sim_per_wall"] / r["rate"] - 1) <= RATE_BAND and \
            abs(r["odom_slope"] / r["rate"] - 1) <= RATIO_BAND
        ok &= good
        print(f"{r['rate']:>5g} {r['run']:>3} {r['sim_s']:>11.2f} {r['wall_s']:>7.2f} "
              f"{r['sim_per_wall']:>8.3f} {r['odom_slope']:>10.3f}{'' if good else '  (off)'}")
    base = [r for r in rows if r["rate"] == 1.0]
    if base:
        wall_per_sim_1 = np.median([r["wall_s"] / r["sim_s"] for r in base])
        for rate in sorted({r["rate"] for r in rows} - {1.0}):
            ratio = np.median([r["wall_s"] / r["sim_s"] for r in rows if r["rate"] == rate]) \
                / wall_per_sim_1
            good = abs(ratio * rate - 1) <= RATIO_BAND
            ok &= good
            print(f"wall time per simulated second at rate {rate:g} / at rate 1: {ratio:.3f} "
                  f"(1/{rate:g} = {1 / rate:.3f}){'' if good else '  (off)'}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sim_time_rate.json").write_text(json.dumps(rows, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
