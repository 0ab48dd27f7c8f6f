"""From a robot's recorded runs to its default check: how long each step takes, and how the
identified robot's check compares with the paper car's.

    python benchmarks/identified_pipeline.py [--robot rpp_diffdrive] [--runs 240]
        [--duration 4] [--epochs 300] [--hidden 256] [--repeat 10]
        [--work data/identified_pipeline] [--out benchmarks/results] [--reuse]

The commands a user runs (docs/robots.md, "A robot from its recorded runs"), each as its
own process on one torch thread, timed end to end:

1. ``record-runs``: ``--runs`` runs of ``--duration`` s of the foreign robot (default
   config/robots/rpp_diffdrive.yaml: a pure pursuit with actuator lag and non-uniform noise
   the identification is not told about), started at twice its initial spread. The
   default 240 x 4 s is the same 16 minutes of 50 Hz driving as 40 runs of 20 s, with six
   times the transients a fit learns from (docs/robots.md says why). Not part of the
   robot's cost: a real robot's bags are recorded anyway.
2. ``identify`` on ``/odom``, the runs' ReferenceTrajectory (as benchmarks/identified_robot.py,
   whose accuracy table this robot's network then serves) and ``/cmd_vel``, a sixth held out.
3. ``train --robot FILE --arch trajectory``: data generation on the identified closed
   loop, the all-steps network (``--hidden`` x 3, bilinear skip, ``--epochs``) and its
   calibration against the identified model (the split comes from train's own JSON).

Then the default check (importance, 1,000 samples) on the car's default-spread scenarios,
median of ``--repeat`` seeds: the identified robot on its trained network, on its exact
closed loop, and the paper car on its shipped network, side by side in one process
(benchmarks/robot_check_time.py); where the network is wrong, per band of reference
speed (:func:`network_error_by_speed`), and the calibrated bounds it carries by speed floor
(:func:`calibration_record`). Writes identified_pipeline.json / .md / .png to
``--out``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)
import robot_check_time  # noqa: E402

BUDGET_S = 45 * 60   # identify + train + calibrate, the figure this benchmark checks


def run(args: list[str]) -> tuple[float, str]:
    """(wall time [s], stdout) of one ``density-planner`` command; its failure stops the run."""
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "density_planner_ros.cli", *args],
                         capture_output=True, text=True, env={**os.environ,
                                                              "OMP_NUM_THREADS": "1"})
    if out.returncode != 0:
        raise SystemExit(f"density-planner {' '.join(args[:1])} failed:\n{out.stderr[-2000:]}")
    return time.perf_counter() - t0, out.stdout


def last_json(text: str) -> dict:
    """The JSON object a command printed last (train prints one after its progress)."""
    return json.loads(text[text.rindex("\n{") + 1 if "\n{" in text else text.index("{"):])


#: reference-speed bands [m/s] of :func:`network_error_by_speed`
SPEED_BANDS = ((0.0, 0.1), (0.1, 0.3), (0.3, 0.6), (0.6, 1.0), (1.0, 2.0))


def network_error_by_speed(robot: Path, draws: int = 3000, seed: int = 5) -> list[dict]:
    """Where the trained network is wrong: the worst world-frame position error over one
    segment of its flow against the identified loop's exact one (as the calibration
    measures it), per band of reference speed, on draws of
    the default support (5 sigma) with reference controls over the whole control range."""
    from density_planner_ros.core.density.calibration import position_error
    from density_planner_ros.core.density.flow import ExactFlow, make_flow
    from density_planner_ros.core.model.config import load_robot
    cfg = load_robot(robot)
    rng = np.random.default_rng(seed)
    std, db = np.asarray(cfg.initial_std), np.asarray(cfg.disturbance_bounds)
    e0 = np.clip(rng.normal(size=(draws, len(std))) * std, -5 * std, 5 * std)
    d = np.clip(rng.normal(size=(draws, len(db))) * db / 3, -db, db)
    u = rng.uniform(cfg.control_low, cfg.control_high, size=(draws, 2))
    net = make_flow("network", cfg).push(e0.astype(np.float32), d.astype(np.float32),
                                         u.astype(np.float32), cfg.horizon).e
    exact = ExactFlow(cfg).push(e0, d, u, cfg.horizon).e
    err = position_error(cfg, net, exact).max(axis=0)
    rows = []
    for lo, hi in SPEED_BANDS:
        m = (u[:, 0] >= lo) & (u[:, 0] < hi)
        rows.append({"v_ref": [lo, hi], "draws": int(m.sum()),
                     "median_m": float(np.median(err[m])),
                     "p99_m": float(np.quantile(err[m], 0.99))})
    return rows


def calibration_record(robot: Path) -> dict:
    """The calibration the robot's trained network carries (train's, or a later
    ``calibrate``'s): its bound over all draws and per reference speed floor."""
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.model.config import load_robot
    return dict(make_flow("network", load_robot(robot)).model.metadata["calibration"])


def build(args: argparse.Namespace, work: Path, robot: Path) -> tuple[dict, dict]:
    """Record, identify and train (module doc, steps 1-3): (timing [s], the network's
    validation error and calibrated bound)."""
    runs = work / "runs"
    work.mkdir(parents=True, exist_ok=True)
    for old in [*runs.glob("*.mcap"), *work.glob("identified*")]:
        old.unlink()
    timing: dict[str, float] = {}
    print(f"record-runs: {args.runs} runs of {args.duration:g} s", flush=True)
    timing["record_s"], _ = run(["record-runs", "--robot", args.robot, "--runs",
                                 str(args.runs), "--duration", str(args.duration),
                                 "--initial-spread", "2", "--out", str(runs), "--quiet"])
    print("identify", flush=True)
    timing["identify_s"], _ = run(["identify", *map(str, sorted(runs.glob("*.mcap"))),
                                   "--out", str(robot), "--held-out", str(1 / 6),
                                   "--plan-topic", "/reference_trajectory", "--json",
                                   "--quiet"])
    print(f"train: {args.hidden} x 3 bilinear, {args.epochs} epochs", flush=True)
    timing["train_command_s"], text = run(["train", "--robot", str(robot), "--arch",
                                           "trajectory", "--epochs", str(args.epochs),
                                           "--hidden", str(args.hidden), "--skip", "bilinear",
                                           "--quiet"])
    trained = last_json(text)
    timing.update({f"train_{k}": v for k, v in trained["timing"].items()})
    return timing, {k: trained[k] for k in ("state_rmse_percent_of_range",
                                             "calibration_max_bound_m")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="rpp_diffdrive", help="the foreign robot to record")
    ap.add_argument("--runs", type=int, default=240)
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--epochs", type=int, default=300)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--work", default="data/identified_pipeline")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    ap.add_argument("--reuse", action="store_true", help="take the robot trained by an "
                    "earlier run in --work and that run's timing from --out; time the "
                    "checks again")
    args = ap.parse_args(argv)
    work, out = Path(args.work), Path(args.out)
    robot = work / "identified.yaml"
    previous = out / "identified_pipeline.json"
    if args.reuse and robot.is_file() and previous.is_file():
        stored = json.loads(previous.read_text(encoding="utf-8"))
        timing, network = stored["timing"], stored["network"]
    else:
        timing, network = build(args, work, robot)
    total = timing["identify_s"] + timing["train_command_s"]

    print("check times", flush=True)
    network_rows = robot_check_time.check_times(str(robot), "network", args.repeat)
    exact_rows = robot_check_time.check_times(str(robot), "exact", args.repeat)
    by_speed = network_error_by_speed(robot)
    cal = calibration_record(robot)
    system = robot.stem
    lines = [
        f"{args.runs} recorded runs of {args.duration:g} s of {args.robot}; identify + train "
        f"+ calibrate {total / 60:.1f} min (budget {BUDGET_S / 60:.0f} min): identify "
        f"{timing['identify_s']:.0f} s, data {timing['train_data_s']:.0f} s, train "
        f"{timing['train_train_s']:.0f} s, calibrate {timing['train_calibrate_s']:.0f} s "
        f"(recording {timing['record_s']:.0f} s, not counted); network validation state "
        f"RMSE {network['state_rmse_percent_of_range']} % of range, calibrated bound "
        f"{1e3 * network['calibration_max_bound_m']:.2f} mm",
        "", robot_check_time.table(network_rows, system, "network"),
        "", robot_check_time.table(exact_rows, system, "exact"),
        "", "| reference speed [m/s] | draws | network's worst position error over a segment:"
        " median | p99 |", "|---|---|---|---|"] + [
        f"| {r['v_ref'][0]:g}-{r['v_ref'][1]:g} | {r['draws']} | {1e3 * r['median_m']:.1f} mm "
        f"| {1e3 * r['p99_m']:.1f} mm |" for r in by_speed] + [
        "", "| plans at reference speeds of at least [m/s] | calibration draws | the "
        "network's calibrated bound (largest step) |", "|---|---|---|",
        f"| any | {cal['draws']} | {1e3 * cal['max_bound']:.1f} mm |"] + [
        f"| {r['min_speed']:g} | {r['draws']} | {1e3 * r['max_bound']:.1f} mm |"
        for r in cal.get("by_min_speed", [])]
    print("\n".join(lines))
    out.mkdir(parents=True, exist_ok=True)
    (out / "identified_pipeline.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out / "identified_pipeline.json").write_text(json.dumps(
        {"args": vars(args), "timing": timing, "total_s": total, "budget_s": BUDGET_S,
         "network": network,
         "check_network": network_rows, "check_exact": exact_rows,
         "network_error_by_speed": by_speed,
         "calibration": {**{k: v for k, v in cal.items()
                            if k not in ("first_segment", "chained_segments", "by_min_speed")},
                         "by_min_speed": [{k: r[k] for k in ("min_speed", "draws", "max_bound")}
                                          for r in cal.get("by_min_speed", [])]}}, indent=1),
        encoding="utf-8")

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    parts = [("identify", timing["identify_s"]), ("data", timing["train_data_s"]),
             ("train", timing["train_train_s"]), ("calibrate", timing["train_calibrate_s"])]
    left = 0.0
    for k, (name, secs) in enumerate(parts):
        a.barh([0], [secs / 60], left=left, color=f"C{k}", label=f"{name} {secs / 60:.1f} min")
        left += secs / 60
    a.axvline(BUDGET_S / 60, color="k", ls="--", label="45 min budget")
    a.set_yticks([])
    a.set_xlabel("minutes on one core")
    a.set_title("identify + train + calibrate")
    a.legend(fontsize=8, loc="upper right")
    names = [r["scenario"].removeprefix("car_") for r in network_rows]
    x = range(len(names))
    for k, (label, key, rows) in enumerate((("paper car, network", "car_s", network_rows),
                                            ("identified, network", "robot_s", network_rows),
                                            ("identified, exact loop", "robot_s", exact_rows))):
        b.bar([i + (k - 1) * 0.27 for i in x], [1e3 * r[key] for r in rows], width=0.27,
              label=label, color=f"C{k}")
    b.set_xticks(list(x), names, rotation=30, fontsize=8)
    b.set_yscale("log")
    b.set_ylabel("median default check [ms]")
    b.set_title("check time, car scenarios")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "identified_pipeline.png", dpi=100)
    return 0


if __name__ == "__main__":
    sys.exit(main())
