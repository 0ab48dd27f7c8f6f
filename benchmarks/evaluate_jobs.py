"""Scale-out of the planning evaluation over a Dask cluster of separate processes: wall
time at 1, 2 and 4 workers, and that every run gives the same report.

    OMP_NUM_THREADS=1 python benchmarks/evaluate_jobs.py [--system hovercraft] [--envs 4]
        [--seed 7] [--workers 1 2 4] [--out benchmarks/results]

Per worker count N: a ``dask scheduler`` process on 127.0.0.1 (tcp, a free port) and a
``dask worker`` process with N single-threaded worker processes connected to it over tcp;
this process is the client and runs ``evaluate(..., scheduler="tcp://127.0.0.1:PORT")``
(analysis/evaluation/runner.py: each (environment, method) is one planning task, each
distinct feasible plan one truth task). The environments are drawn here, the tasks run in
the workers. First the same evaluation in this process alone (``jobs=1``, no cluster) as
the reference report. Prints one row per N (the worker processes' start-up until they are
registered, the evaluation's wall time, its speed-up over one worker, the load average),
whether every report equals the reference (all but the times), and writes
evaluate_jobs.json and evaluate_jobs.png. On a machine with C cores the speed-up is bounded
by C: more workers than cores only add their start-up and scheduling, which is what the
4-worker row of a 2-core machine shows.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from dask.distributed import Client  # noqa: E402

from density_planner_ros.analysis.evaluation import evaluate, without_times  # noqa: E402

DASK = str(Path(sys.executable).with_name("dask"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cluster_run(args: argparse.Namespace, workers: int) -> dict:
    """Scheduler and worker processes for one run, the evaluation on them, then both
    stopped (by their own process ids)."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    t0 = time.perf_counter()
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], **quiet)]
    try:
        procs.append(subprocess.Popen(
            [DASK, "worker", address, "--nworkers", str(workers), "--nthreads", "1",
             "--host", "127.0.0.1", "--no-dashboard"], **quiet))
        with Client(address, timeout=120) as client:
            client.wait_for_workers(workers, timeout=300)
        startup = time.perf_counter() - t0
        load0 = os.getloadavg()[0]
        t1 = time.perf_counter()
        report = evaluate(args.system, seed=args.seed, envs=args.envs, scheduler=address)
        wall = time.perf_counter() - t1
        return {"workers": workers, "startup_s": startup, "wall_time_s": wall,
                "load_average": [load0, os.getloadavg()[0]], "report": report}
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="hovercraft", choices=("car", "hovercraft"))
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    t0 = time.perf_counter()
    reference = evaluate(args.system, seed=args.seed, envs=args.envs)
    alone = time.perf_counter() - t0
    ref = without_times(reference.to_dict())
    runs = [_cluster_run(args, n) for n in args.workers]
    same = all(without_times(r.pop("report").to_dict()) == ref for r in runs)
    base = runs[0]["wall_time_s"]
    cores = os.cpu_count()
    print(f"\n{args.system}, {args.envs} environments of seed {args.seed}, "
          f"config/evaluation.yaml settings, {cores} cores\n")
    print(f"in this process alone (jobs 1, no cluster): {alone:.1f} s\n")
    print("| Dask workers | worker start-up | evaluate wall time | speed-up vs 1 worker "
          "| load average (start, end) |\n|---|---|---|---|---|")
    for r in runs:
        print(f"| {r['workers']} | {r['startup_s']:.1f} s | {r['wall_time_s']:.1f} s | "
              f"{base / r['wall_time_s']:.2f}x | {r['load_average'][0]:.1f}, "
              f"{r['load_average'][1]:.1f} |")
    print(f"\nevery report equals the one of a single process (all but the times): {same}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "evaluate_jobs.json").write_text(json.dumps(
        {"system": args.system, "envs": args.envs, "seed": args.seed, "cores": cores,
         "alone_s": alone, "runs": runs, "identical": same}, indent=1))
    fig, ax = plt.subplots(figsize=(5, 3.2))
    n = [r["workers"] for r in runs]
    speed = [base / r["wall_time_s"] for r in runs]
    ax.plot(n, speed, "o-", color="tab:blue", label="measured")
    ax.plot(n, [min(k, cores or 1) for k in n], "--", color="tab:gray",
            label=f"ideal on {cores} cores")
    for k, s, r in zip(n, speed, runs):
        ax.annotate(f"{r['wall_time_s']:.0f} s", (k, s), textcoords="offset points",
                    xytext=(0, 6), ha="center", fontsize=8)
    ax.set_xticks(n)
    ax.set_xlabel("Dask worker processes (tcp, 127.0.0.1)")
    ax.set_ylabel("speed-up vs 1 worker")
    ax.set_title(f"evaluate {args.system}, {args.envs} envs", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "evaluate_jobs.png", dpi=110)
    print(f"wrote {out / 'evaluate_jobs.json'} and {out / 'evaluate_jobs.png'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
