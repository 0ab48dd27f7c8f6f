"""Latency and accuracy of the risk estimators, taking turns seed by seed.

    python benchmarks/risk_latency.py [--repeats 20] [--samples 1000] [--out benchmarks/results]

For the car and the hovercraft, one 50-step segment (the first segment of
config/scenarios/car_rare.yaml and hovercraft_straight_one.yaml), 1,000 samples:
the faithful barycentric estimator (paper's network, Delaunay per step), the fast
default (importance sampling through the all-steps network) and Monte Carlo through
the same network, ``--repeats`` seeds each, taking turns seed by seed (a noisy machine's
slow spells fall on all three alike). Each estimator runs in a process of its own, as in
a node: in one shared process the faithful estimator's large arrays left glibc's heap in
a state that cost the default check 2-3 ms (39x against 43-45x in two runs of the same
calls in separate processes). Prints median time per segment, the
speed-up over barycentric, and the error against true-system ground truth
(median |estimate / truth - 1| and the range of estimate / truth; the truth is sized for a
standard error of at most 1.5 %, 2 * 10^7 rollouts at most). Then a sweep over
sample counts (time and error against samples, PNG) and the fast default at
512,000 samples.

``--timing-only``: the profile and the median times with the speed-ups only (no ground
truth, sweep or 512,000 samples; minutes), and the fast default's median beside its
profile.

First, a per-stage profile of the fast default (``--profile-only`` prints it alone): in
a process of its own, the functions of each stage are wrapped with a clock that charges
each call its own time minus that of the wrapped calls inside it, so every millisecond
of an estimate is charged to exactly one stage (network forward, the true loop's error
flow, clearances and hit counts, re-simulation, proposal, and the rest: bookkeeping;
_stage_profile.py).
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)
from _stage_profile import COLUMNS, StageClock, print_profile  # noqa: E402
from density_planner_ros.analysis.benchmarking import sized_ground_truth  # noqa: E402
from tqdm import tqdm  # noqa: E402

from density_planner_ros.core.density.flow import make_flow  # noqa: E402
from density_planner_ros.core.density.network import fused_linear_available  # noqa: E402
from density_planner_ros.core.risk import make_estimator  # noqa: E402
from density_planner_ros.core.world.scenario import load_scenario  # noqa: E402
from density_planner_ros.resources import share_path  # noqa: E402

CASES = {"car": "car_rare.yaml", "hovercraft": "hovercraft_straight_one.yaml"}
#: (label, estimator, flow)
METHODS = [("barycentric (faithful)", "barycentric", "paper-network"),
           ("importance (fast default)", "importance", "network"),
           ("monte_carlo", "monte_carlo", "network")]


def truth_apart(sc):
    """The ground truth, computed in a child process: the 10^7 rollouts' large arrays leave
    glibc's heap in a state (its dynamic mmap threshold raised) that slowed every later
    1,000-sample check of the same process by a third (17.5 -> 23.6 ms on the car segment,
    one core): the timings must not pay for the truth."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(sized_ground_truth, sc, 4242, rel_se=0.015).result()


def one_segment(system: str):
    sc = load_scenario(share_path("config", "scenarios", CASES[system]))
    return replace(sc, controls=sc.controls[:1])


class Timed(NamedTuple):
    """What the tables need of one estimate (sent back from a worker process)."""

    compute_time_s: float
    total_risk: float
    total_risk_upper: float
    #: the worker's CPU time for the estimate (on a shared machine it counts the check's
    #: own work, not the time slices other jobs took from it)
    cpu_time_s: float


_SEGMENT: dict = {}          # a worker process's segment and flow


def _worker_setup(system: str, flow: str) -> None:
    sc = one_segment(system)
    _SEGMENT.update(sc=sc, flow=make_flow(flow, sc.config))


def _worker_run(estimator: str, samples: int, seeds) -> list[Timed]:
    sc, flow = _SEGMENT["sc"], _SEGMENT["flow"]
    out = []
    for s in seeds:
        est = make_estimator(estimator, samples=samples, seed=s)
        t0 = time.process_time()
        r = est.estimate(sc, flow)
        out.append(Timed(r.compute_time_s, r.total_risk, r.total_risk_upper,
                         time.process_time() - t0))
    return out


def _worker_profile(samples: int, seeds) -> dict[str, float]:
    """Median milliseconds per stage of the fast default (and ``total``), the stages'
    functions wrapped in this process (a worker of its own: the timed ones run unwrapped)."""
    sc, flow = _SEGMENT["sc"], _SEGMENT["flow"]
    clock = StageClock()
    clock.install()
    return clock.profile(lambda s: make_estimator("importance", samples=samples, seed=s)
                         .estimate(sc, flow), seeds)


def stage_profile(repeats: int, samples: int) -> dict[str, dict[str, float]]:
    """Print and return the median milliseconds per stage of the fast default, on one
    thread (a check of more than one chunk counts its chunks on every core otherwise)."""
    report = {}
    for system in CASES:
        w = Worker(system, "importance", "network")
        report[system] = w.pool.submit(_worker_profile, samples, list(range(repeats))).result()
        w.close()
    print_profile(report, "system")
    print(f"(fast default, one 50-step segment, {samples:,} samples, one thread; median CPU "
          f"time per stage over {repeats} seed(s): they need not add up to the median total)")
    return report


class Worker:
    """One estimator's process for one system's segment (spawned: it imports this module,
    so _common's OMP_NUM_THREADS=1 holds there too; warmed up)."""

    def __init__(self, system: str, estimator: str, flow: str):
        self.estimator = estimator
        self.pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_worker_setup, initargs=(system, flow))
        self.run(1000, [10**6])        # warm-up: first calls pay for allocation and imports

    def run(self, samples: int, seeds) -> list[Timed]:
        return self.pool.submit(_worker_run, self.estimator, samples, list(seeds)).result()

    def close(self) -> None:
        self.pool.shutdown()


def large_only() -> int:
    """Median time of the fast default at 512,000 samples, 3 seeds per system, and where
    the time of one such estimate goes."""
    stage_profile(1, 512_000)
    print("| system | importance, 512,000 samples: median time | estimates |\n|---|---|---|")
    for system in CASES:
        w = Worker(system, "importance", "network")
        big = w.run(512_000, range(3))
        w.close()
        print(f"| {system} | {statistics.median(r.compute_time_s for r in big):.2f} s | "
              + ", ".join(f"{r.total_risk:.3e}" for r in big) + " |")
    return 0


def network_path() -> str:
    """Which products the all-steps network's check runs on (DensityNet.errors_at)."""
    return ("oneDNN fused linear (torch.ops.mkldnn._linear_pointwise)"
            if fused_linear_available() else "torch.addmm (this torch has no oneDNN)")


def print_beside(profile: dict[str, dict[str, float]], medians: dict[str, float]) -> None:
    """The fast default's median time per segment beside where its milliseconds go (the
    profile's stages in CPU time, from its own run: its total need not equal the timed
    median)."""
    print("| system | fast default: median time | " + " | ".join(
        f"profile: {s}" for s in COLUMNS) + " |\n|---|---|" + "---|" * len(COLUMNS))
    for system, med in medians.items():
        print(f"| {system} | {1000 * med:.1f} ms | "
              + " | ".join(f"{profile[system][s]:.2f} ms" for s in COLUMNS) + " |")


def timing_only(repeats: int, samples: int) -> int:
    """The per-stage profile and the median times (the three estimators taking turns seed
    by seed, each in its process), speed-ups against the faithful estimator, and the two
    side by side; no ground truth."""
    profile = stage_profile(repeats, samples)
    print("| system | estimator | median time per segment | speed-up vs barycentric | "
          "median CPU time | speed-up in CPU time |\n|---|---|---|---|---|---|")
    medians = {}
    for system in CASES:
        workers = {label: Worker(system, est, flow) for label, est, flow in METHODS}
        runs: dict[str, list[Timed]] = {label: [] for label, _, _ in METHODS}
        for s in tqdm(range(repeats), desc=system, unit="seed", leave=False):
            for label, _, _ in METHODS:
                runs[label] += workers[label].run(samples, [s])
        for w in workers.values():
            w.close()
        med = {label: statistics.median(r.compute_time_s for r in rs)
               for label, rs in runs.items()}
        cpu = {label: statistics.median(r.cpu_time_s for r in rs) for label, rs in runs.items()}
        base = METHODS[0][0]
        for label in med:
            print(f"| {system} | {label} | {1000 * med[label]:.1f} ms | "
                  f"{med[base] / med[label]:.0f}x | {1000 * cpu[label]:.1f} ms | "
                  f"{cpu[base] / cpu[label]:.0f}x |")
        medians[system] = med[METHODS[1][0]]
    print_beside(profile, medians)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--sweep-repeats", type=int, default=5)
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--profile-only", action="store_true",
                    help="only print the per-stage profile of the fast default")
    ap.add_argument("--large-only", action="store_true",
                    help="only time the fast default at 512,000 samples (no ground truth, "
                         "nothing written): a quick check of the large-sample target")
    ap.add_argument("--timing-only", action="store_true",
                    help="the profile and the timing table only (no ground truth, sweep or "
                         "512,000 samples, nothing written): minutes instead of an hour")
    args = ap.parse_args()
    print(f"network products: {network_path()}")
    if args.large_only:
        return large_only()
    if args.profile_only:
        stage_profile(args.repeats, args.samples)
        return 0
    if args.timing_only:
        return timing_only(args.repeats, args.samples)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report: dict = {"profile_ms": stage_profile(args.repeats, args.samples)}
    workers: dict[str, dict[str, Worker]] = {}
    print("| system | estimator | median time per segment | speed-up vs barycentric | "
          "median abs error | estimate / truth (min..max) | upper bound >= truth |\n"
          "|---|---|---|---|---|---|---|")
    for system in CASES:
        gt = truth_apart(one_segment(system))
        workers[system] = {label: Worker(system, est, flow) for label, est, flow in METHODS}
        rows = {}
        # the estimators take turns seed by seed, so a slow spell of a noisy machine falls
        # on all of them and the speed-ups compare like with like
        by_method: dict[str, list] = {label: [] for label, _, _ in METHODS}
        for s in tqdm(range(args.repeats), desc=system, unit="seed", leave=False):
            for label, _, _ in METHODS:
                by_method[label] += workers[system][label].run(args.samples, [s])
        for label, res in by_method.items():
            ratio = np.array([r.total_risk / gt.total_risk for r in res])
            rows[label] = {"median_time_s": statistics.median(r.compute_time_s for r in res),
                           "median_abs_error": float(np.median(np.abs(ratio - 1))),
                           "ratio_min": float(ratio.min()), "ratio_max": float(ratio.max()),
                           "ratios": ratio.tolist(),
                           "upper_covers": int(sum(r.total_risk_upper >= gt.total_risk
                                                   for r in res)), "seeds": len(res)}
        base = rows[METHODS[0][0]]["median_time_s"]
        for label, r in rows.items():
            print(f"| {system} | {label} | {1000 * r['median_time_s']:.1f} ms | "
                  f"{base / r['median_time_s']:.0f}x | {r['median_abs_error']:.2f} | "
                  f"{r['ratio_min']:.2f}..{r['ratio_max']:.2f} | "
                  f"{r['upper_covers']}/{r['seeds']} |")
        big = workers[system][METHODS[1][0]].run(512_000, range(3))
        rows["importance@512000"] = {"median_time_s": statistics.median(r.compute_time_s for r in big),
                                     "ratios": [r.total_risk / gt.total_risk for r in big]}
        print(f"| {system} | importance, 512,000 samples | "
              f"{rows['importance@512000']['median_time_s']:.2f} s | | | "
              + "..".join(f"{x:.2f}" for x in sorted(rows['importance@512000']['ratios'])[::2]) + " |")
        report[system] = {"truth": gt.total_risk, "truth_se": gt.standard_error(),
                          "truth_rollouts": gt.rollouts, "methods": rows}
    print_beside(report["profile_ms"], {s: report[s]["methods"][METHODS[1][0]]["median_time_s"]
                                        for s in CASES})
    print("(truth: " + ", ".join(f"{s} {r['truth']:.3e} +- {r['truth_se']:.1e} from "
                                  f"{r['truth_rollouts']:.0e} rollouts"
                                  for s, r in ((s, report[s]) for s in CASES))
          + ")")

    # sweep: time and error against sample count
    counts = [500, 1000, 2000, 4000, 8000]
    fig, axes = plt.subplots(2, len(CASES), figsize=(11, 7), sharex=True)
    for col, system in enumerate(CASES):
        truth = report[system]["truth"]
        sweep = {}
        for label, est, _ in METHODS:
            t_med, e_med = [], []
            for n in tqdm(counts, desc=f"sweep {system} {est}", leave=False):
                res = workers[system][label].run(n, range(args.sweep_repeats))
                t_med.append(statistics.median(r.compute_time_s for r in res))
                e_med.append(float(np.median([abs(r.total_risk / truth - 1) for r in res])))
            sweep[label] = {"samples": counts, "time_s": t_med, "abs_error": e_med}
            axes[0, col].plot(counts, t_med, marker="o", label=label)
            axes[1, col].plot(counts, e_med, marker="o", label=label)
        report[system]["sweep"] = sweep
        axes[0, col].set_title(f"{system}: one 50-step segment, truth {truth:.1e}")
        axes[0, col].set_ylabel("median time per segment [s]")
        axes[1, col].set_ylabel("median |estimate / truth - 1|")
        axes[1, col].set_xlabel("samples")
        for ax in axes[:, col]:
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    for ws in workers.values():
        for w in ws.values():
            w.close()
    fig.savefig(out / "risk_latency.png", dpi=120)
    (out / "risk_latency.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'risk_latency.png'} and {out / 'risk_latency.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
