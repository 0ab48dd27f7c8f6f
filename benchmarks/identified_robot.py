"""A robot the package does not know, identified from its recorded runs: its risk estimates
beside the paper car model's, against true-system Monte Carlo of the robot itself.

    python benchmarks/identified_robot.py [--robot rpp_diffdrive] [--runs 240]
        [--duration 4] [--initial-spread 2] [--cases 8] [--first-case 0] [--seeds 40] [--samples 1000] [--epochs 30]
        [--train-trajectories 0] [--no-actuator-lag] [--out benchmarks/results]
        [--work DIR] [--reuse]

1. **Record.** ``--runs`` runs of ``--duration`` s of the foreign robot (default the pure
   pursuit with actuator lag and truncated-Gaussian noise of
   config/robots/rpp_diffdrive.yaml), recorded as rosbag2 MCAP by ``record-runs`` (seed
   0): the identification is told nothing about its controller, its lag or its noise.
   Each run starts from a kinematic error drawn with ``--initial-spread`` (default 2) times
   the robot's initial std (its actuator state and disturbance as the robot's own): the
   check's rare events come from the 2-3 sigma starts, and wider starts put the fit's
   data there (chosen on cases 10 and 11: the identified dynamics' error there went from
   14x and 3.5x to 1.0x and 1.3x). Many short runs rather than few long ones: each run holds one transient from an initial
   error drawn from the robot's initial distribution, and the rare late collisions of a
   check come from that distribution's tail (2-3 sigma errors not yet decayed), which a
   fit learns only from transients; past them a run repeats the steady state. The
   default, 240 runs of 4 s (two horizons each), is the same 16 minutes of driving as 48
   runs of 20 s with five times the transients.
2. **Identify.** ``identify`` (with the actuator state from the odometry's twist unless
   ``--no-actuator-lag``; with it and the recorded cmd_vel the controller is the
   regression of the commands, ``--epochs`` only counts without them) on ``/odom`` and the
   runs' ReferenceTrajectory (the
   references the cases' checks are given as controls; a check of a ``nav_msgs/Path``
   through the path monitor would fit on the stamped ``/plan`` instead), a sixth of the runs
   held out for the fit's own quality figures.
3. **Cases.** ``--cases`` rare-event paths from ``--first-case`` on (the table's are 0-7;
   the fit's settings were chosen on 8-15), none of them recorded (seed 1000 + i): two
   segments of random reference controls, a 5 cm obstacle beside the reference, placed
   from 100,000 rollouts of the true robot so that a target fraction (alternately 3e-4 and
   6e-5) of them pass beyond its edge at one step (early or late, left or right); a
   rollout inside the obstacle for several steps counts each, so the Eq. 3 truth is larger
   early, smaller late.
4. **Truth.** True-system Monte Carlo of the foreign loop (its own 5-dimensional
   uncertainty: the kinematic error and the actuators' state; its disturbance), sized by
   ``sized_ground_truth`` (>= 200 / p rollouts, standard error <= 5 %, at most 8 * 10^6);
   kept in ``--work`` (truth_<case>.json) and reused while the robot and the case are the
   same.
5. **Estimates.** The importance estimator (``--samples``, seeds 0..``--seeds``-1) on the
   closed loop of (a) the identified robot (its robot file's uncertainty: the initial error
   std, the actuator state's from the data; the fitted disturbance model, its shape and
   bounds; its margin, the obstacle inflation of the upper bound, the larger of the
   held-out residual's quantile over typical windows and over windows starting >= 2 sigma
   out, per held-out run its worst: ``report.margin``) and (b) the paper car (its defaults),
   both through the exact closed loop of their model (``flow exact``): the model's error
   alone, without a network's. Per case: mean estimate / truth and its range, the fraction
   of seeds whose upper bound covers the truth.
6. **Timing.** identify; with ``--train-trajectories N > 0`` also ``train`` (an all-steps
   network of 128 x 3 on N trajectories, 10 epochs) and its calibration, on the identified
   robot.

Writes identified_robot.json / .png / .md to ``--out`` and prints the table.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)

from density_planner_ros.analysis.benchmarking import sized_ground_truth  # noqa: E402
from density_planner_ros.analysis.identification import fitting, report  # noqa: E402
from density_planner_ros.analysis.identification.recordings import Topics  # noqa: E402
from density_planner_ros.analysis.recorded_runs import RunSettings, record_runs  # noqa: E402
from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.model.config import load_robot  # noqa: E402
from density_planner_ros.core.model.systems import TrackingSystem  # noqa: E402
from density_planner_ros.core.risk import make_estimator  # noqa: E402
from density_planner_ros.core.risk.ground_truth import closed_loop_states  # noqa: E402
from density_planner_ros.core.world.scenario import build_scenario  # noqa: E402

RADIUS = 0.05
TARGETS = (3e-4, 6e-5)
PLACEMENT_ROLLOUTS = 100_000


def make_case(truth_cfg, i: int):
    """Reference and obstacle of case i (module doc, step 3)."""
    rng = np.random.default_rng(1000 + i)
    controls = np.column_stack([rng.uniform(0.5, 1.0, 2), rng.uniform(-0.5, 0.5, 2)])
    start = np.array([0.0, 0.0, 0.0])
    L = truth_cfg.horizon
    base = build_scenario(truth_cfg, start, controls.tolist(), L, [])
    states = list(closed_loop_states(base, PLACEMENT_ROLLOUTS, np.random.default_rng(7 + i)))
    step = int(rng.integers(15, 40)) + (L if i % 4 >= 2 else 0)
    ref = TrackingSystem(truth_cfg).reference_rollout(start, controls, L)[step]
    normal = np.array([-math.sin(ref[2]), math.cos(ref[2])]) * (1 if i % 2 == 0 else -1)
    offset = (states[step][:, :2] - ref[:2]) @ normal
    edge = float(np.quantile(offset, 1 - TARGETS[(i // 2) % 2]))
    center = ref[:2] + (edge + RADIUS) * normal
    obstacle = [{"center": center.tolist(), "radius": RADIUS}]
    return start, controls, L, obstacle, step


def case_truth(truth_cfg, start, controls, L: int, obstacle, cache: Path) -> dict:
    """True-system Monte Carlo of a case (module doc, step 4): it depends on the robot and
    the case only, so it is kept in ``cache`` and taken from there while both are the same."""
    key = json.dumps({"robot": truth_cfg.to_dict(), "start": np.asarray(start).tolist(),
                      "controls": np.asarray(controls).tolist(), "steps": L,
                      "obstacle": obstacle}, sort_keys=True)
    if cache.is_file():
        stored = json.loads(cache.read_text(encoding="utf-8"))
        if stored.get("key") == key:
            return stored["truth"]
    t0 = time.perf_counter()
    gt = sized_ground_truth(build_scenario(truth_cfg, start, np.asarray(controls).tolist(), L,
                                           obstacle),
                            seed=2026, minimum=200_000, maximum=8_000_000, rel_se=0.05)
    out = {"truth": gt.total_risk, "truth_se": gt.standard_error(),
           "truth_rollouts": gt.rollouts, "truth_time_s": time.perf_counter() - t0}
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps({"key": key, "truth": out}), encoding="utf-8")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="rpp_diffdrive")
    ap.add_argument("--runs", type=int, default=240)
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--initial-spread", type=float, default=2.0,
                    help="the recorded runs' kinematic start error std in the robot's own")
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--first-case", type=int, default=0,
                    help="the first case's index (8 and on: cases the table does not report)")
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--train-trajectories", type=int, default=0)
    ap.add_argument("--no-actuator-lag", action="store_true",
                    help="identify the kinematic error only (no actuator state)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    ap.add_argument("--work", default="data/identified_robot")
    ap.add_argument("--reuse", action="store_true",
                    help="take the robot file identified by an earlier run in --work (its "
                         "margin measured again from --work/runs)")
    args = ap.parse_args()
    out, work = Path(args.out), Path(args.work)
    out.mkdir(parents=True, exist_ok=True)
    truth_cfg = load_robot(args.robot)
    timing: dict[str, float] = {}

    robot_file = work / "identified.yaml"
    if args.reuse and robot_file.is_file():
        bags = sorted((work / "runs").glob("*.mcap"))
        if bags:  # the margin as the current code measures it, from the same held-out runs
            report.remeasure_margin(robot_file, bags, topics=Topics(plan="/reference_trajectory"))
        ident_cfg = load_robot(robot_file)
        fit_report = dict(ident_cfg.identification)
        timing["identify_s"] = fit_report["compute_time_s"]["total"]
    else:
        t0 = time.perf_counter()
        bags = record_runs(TrackingSystem(truth_cfg), args.runs, work / "runs", seed=0,
                           settings=RunSettings(duration_s=args.duration,
                                                initial_spread=args.initial_spread),
                           progress=False)
        timing["record_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        fit_report = report.identify(bags, robot_file,
                                     topics=Topics(plan="/reference_trajectory"),
                                     settings=fitting.FitSettings(
                                         epochs=args.epochs, held_out=1 / 6,
                                         actuator_lag=not args.no_actuator_lag),
                                     progress=sys.stderr.isatty())
        timing["identify_s"] = time.perf_counter() - t0
        ident_cfg = load_robot(robot_file)
    print(report.table(fit_report))
    car_cfg = load_robot("car")

    if args.train_trajectories > 0:
        from density_planner_ros.core.density import dataset, network, training
        from density_planner_ros.core.density.calibration import calibrate
        from density_planner_ros.core.density.flow import NetworkFlow
        t0 = time.perf_counter()
        data = dataset.generate(ident_cfg, args.train_trajectories, 0, progress=False)
        n_val = max(1, len(data) // 10)
        net, metrics = training.train(
            ident_cfg, data.subset(slice(0, len(data) - n_val)),
            data.subset(slice(len(data) - n_val, None)),
            training.TrainSettings(epochs=10, arch="trajectory", hidden=128, layers=3),
            progress=False)
        timing["train_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        model = network.LoadedModel(net, ident_cfg.system, ident_cfg.to_dict(), {}, None, "")
        calibrate(NetworkFlow(model, ident_cfg), ident_cfg, draws=2000, seed=0)
        timing["calibrate_s"] = time.perf_counter() - t0
        timing["train_validation_rmse_percent"] = metrics["state_rmse_percent_of_range"]

    rows = []
    for i in range(args.first_case, args.first_case + args.cases):
        start, controls, L, obstacle, step = make_case(truth_cfg, i)
        row = {"case": i, "step": step, "obstacle": obstacle[0], "controls": controls.tolist(),
               **case_truth(truth_cfg, start, controls, L, obstacle, work / f"truth_{i}.json")}
        truth = row["truth"]
        for name, cfg in (("identified", ident_cfg), ("car", car_cfg)):
            sc = build_scenario(cfg, start, controls.tolist(), L, obstacle)
            flow = make_flow("exact", cfg)
            est, up, times = [], [], []
            for seed in range(args.seeds):
                r = make_estimator("importance", samples=args.samples, seed=seed).estimate(sc, flow)
                est.append(r.total_risk if r.valid else math.nan)
                up.append(r.total_risk_upper if r.valid else math.nan)
                times.append(r.compute_time_s)
            ratio = [e / truth for e in est] if truth > 0 else []
            valid = [r for r in ratio if not math.isnan(r)]
            row[name] = {"mean_ratio": float(np.mean(valid)) if valid else math.nan,
                         # the mean's own sampling error over the seeds (the truth's se apart)
                         "mean_ratio_se": (float(np.std(valid, ddof=1) / math.sqrt(len(valid)))
                                           if len(valid) > 1 else math.nan),
                         "min_ratio": float(np.nanmin(ratio)) if ratio else math.nan,
                         "max_ratio": float(np.nanmax(ratio)) if ratio else math.nan,
                         "coverage": float(np.mean([u >= truth for u in up])),
                         "ratios": ratio, "median_time_s": statistics.median(times)}
        rows.append(row)
        print(f"case {i}: truth {truth:.2e}; identified {row['identified']['mean_ratio']:.2f}x"
              f" (cover {row['identified']['coverage']:.0%}); car {row['car']['mean_ratio']:.2f}x"
              f" (cover {row['car']['coverage']:.0%})", flush=True)

    lines = ["| case | truth (se) | identified mean/truth ± se [range] | identified upper covers | "
             "paper car mean/truth [range] | paper car upper covers |", "|---|---|---|---|---|---|"]
    for r in rows:
        a, b = r["identified"], r["car"]
        lines.append(f"| {r['case']} | {r['truth']:.2e} ({r['truth_se']:.1e}) | "
                     f"{a['mean_ratio']:.2f} ± {a['mean_ratio_se']:.2f} "
                     f"[{a['min_ratio']:.2f}, {a['max_ratio']:.2f}] | "
                     f"{100 * a['coverage']:.0f}% | {b['mean_ratio']:.2f} [{b['min_ratio']:.2f}, "
                     f"{b['max_ratio']:.2f}] | {100 * b['coverage']:.0f}% |")
    pairs = [r["identified"]["coverage"] for r in rows]
    summary = {"cases_in_0.5_2x": sum(0.5 <= r["identified"]["mean_ratio"] <= 2 for r in rows),
               "identified_pair_coverage": float(np.mean(pairs)) if pairs else math.nan,
               "car_pair_coverage": float(np.mean([r["car"]["coverage"] for r in rows])),
               "cases": len(rows)}
    table = "\n".join(lines)
    print(table)
    print(json.dumps(summary))
    print(json.dumps(timing))
    (out / "identified_robot.md").write_text(report.table(fit_report) + "\n\n" + table + "\n\n"
                                             + json.dumps(summary) + "\n" + json.dumps(timing)
                                             + "\n", encoding="utf-8")
    (out / "identified_robot.json").write_text(json.dumps(
        {"rows": rows, "summary": summary, "timing": timing, "args": vars(args),
         "fit": {k: fit_report[k] for k in ("fit", "noise_model", "held_out_prediction")}},
        indent=1), encoding="utf-8")
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (name, marker) in enumerate((("identified", "o"), ("car", "s"))):
        for r in rows:
            x = r["case"] + (k - 0.5) * 0.2
            ax.scatter([x] * len(r[name]["ratios"]), r[name]["ratios"], marker=marker, s=10,
                       alpha=0.4, color=f"C{k}")
            ax.scatter([x], [r[name]["mean_ratio"]], marker=marker, s=50, color=f"C{k}",
                       label=name if r is rows[0] else None)
    ax.axhspan(0.5, 2.0, color="g", alpha=0.1, label="0.5-2x")
    ax.set_yscale("log")
    ax.set_xlabel("held-out case")
    ax.set_ylabel("estimate / true-system Monte Carlo")
    ax.set_title(f"{args.robot}: identified robot vs paper car model ({args.seeds} seeds)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "identified_robot.png", dpi=100)
    return 0


if __name__ == "__main__":
    sys.exit(main())
