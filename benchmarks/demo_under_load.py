"""The closed-loop demo with the CPU taken from it: does it still reach the goal, and how
much slower?

    python benchmarks/demo_under_load.py [--systems car hovercraft] [--seeds 0 1 2]
        [--busy 2] [--timeout 600] [--domain-id 162] [--out benchmarks/results]

For each robot and seed the bench runs ``density-planner demo --json`` twice in a row:
once as it is ("unloaded": whatever else runs on the machine still runs, so on a shared
machine that baseline is not idle -- the bench prints the load average it saw), once with
``--busy`` busy-loop processes beside it, each pinned to a core of its own
(``os.sched_setaffinity``), as ``stress-ng --cpu`` would be. Printed per run, side by side:
the outcome, the wall time, the loaded run's slowdown against the unloaded one of the same
seed, the first verified plan, and how long the demo was silent once its nodes were up:
the time from the last of the four nodes reported up to the next progress line, both read
from the demo's own timestamped progress lines (``[  12.3 s] ...``, seconds since it
started the first node). A run passes when it reaches the goal with every executed plan
verified. Results go to ``demo_under_load.json`` and ``demo_under_load.png``.

The busy loops die with the bench: they are stopped in a ``finally``, at exit, on
SIGTERM/SIGHUP, and by the kernel if the bench itself is killed (``PR_SET_PDEATHSIG``).
"""
from __future__ import annotations

import argparse
import atexit
import ctypes
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)

from density_planner_ros.graph.processes import NODES  # noqa: E402

#: a progress line of the demo: ``[  12.3 s] text``
PROGRESS = re.compile(r"^\[\s*(-?\d+(?:\.\d+)?) s\] (.*)$")
#: a progress line saying a node appeared on the graph: ``replanner up (1.2 s after its start)``
UP = re.compile(r"^(\w+) up \(")
#: the acceptance: the first progress line within this long of the nodes being up [s]
TALK_WITHIN = 5.0
PR_SET_PDEATHSIG = 1


def _die_with_parent(sig: int = signal.SIGKILL) -> None:
    """In a child, before exec: the kernel sends it ``sig`` when the bench dies."""
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, sig)


class BusyLoops:
    """``n`` busy-loop processes, the i-th pinned to the i-th core this process may use."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.procs: list[subprocess.Popen] = []
        atexit.register(self.stop)

    def start(self) -> list[int]:
        cores = sorted(os.sched_getaffinity(0))
        for i in range(self.n):
            p = subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                 preexec_fn=_die_with_parent, stdin=subprocess.DEVNULL)
            self.procs.append(p)
            os.sched_setaffinity(p.pid, {cores[i % len(cores)]})
        return [cores[i % len(cores)] for i in range(self.n)]

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
        for p in self.procs:
            p.wait()
        self.procs.clear()


@contextmanager
def busy_loops(n: int) -> Iterator[list[int]]:
    """The busy loops while the block runs (stopped however it ends); yields their cores."""
    loops = BusyLoops(n)
    try:
        yield loops.start() if n > 0 else []
    finally:
        loops.stop()


def _raise_exit(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)       # so every ``finally`` (busy loops, the demo) runs


def progress_figures(lines: list[tuple[float, str]]) -> dict:
    """From the demo's progress lines ((its timestamp [s], text)): when the last of the four
    nodes was reported up, the next progress line after that (its time and text), and the
    longest gap between two lines of the run."""
    up = {}
    for t, text in lines:
        m = UP.match(text)
        if m and m.group(1) in NODES:
            up.setdefault(m.group(1), t)
    if len(up) < len(NODES):
        return {"nodes_up_s": None, "first_line_after_up_s": None, "first_line_after_up": None,
                "silent_after_up_s": None, "longest_silence_s": None,
                "missing_up": sorted(set(NODES) - set(up))}
    last = max(up.values())
    gaps = [b[0] - a[0] for a, b in zip(lines, lines[1:])]
    i_last = max(i for i, (t, text) in enumerate(lines)
                 if (m := UP.match(text)) and m.group(1) in NODES)
    nxt = next(((t, text) for t, text in lines[i_last + 1:] if not UP.match(text)), None)
    return {"nodes_up_s": last,
            "first_line_after_up_s": None if nxt is None else nxt[0],
            "first_line_after_up": None if nxt is None else nxt[1],
            "silent_after_up_s": None if nxt is None else round(nxt[0] - last, 2),
            "longest_silence_s": round(max(gaps), 2) if gaps else None, "missing_up": []}


def run_demo_process(system: str, seed: int, args: argparse.Namespace, load: str) -> dict:
    """One ``density-planner demo --json`` in a process of its own (stopped with SIGINT,
    so it stops its nodes, however the bench ends); its summary and progress figures. Its
    node logs and picture go to a temporary directory (``log_dir`` of the row)."""
    logs = Path(tempfile.mkdtemp(prefix=f"demo_under_load_{system}_{seed}_{load}_"))
    cmd = [sys.executable, "-m", "density_planner_ros.cli", "demo", "--system", system,
           "--seed", str(seed), "--timeout", str(args.timeout), "--bag", "none", "--json",
           "--domain-id", str(args.domain_id), "--log-dir", str(logs),
           "--png", str(logs / "demo.png")]
    t0 = time.monotonic()
    # the summary into a file (a pipe read only at the end could fill and stall the demo);
    # SIGINT if the bench dies: the demo then stops its nodes
    summary_file = tempfile.TemporaryFile("w+")
    proc = subprocess.Popen(cmd, stdout=summary_file, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: _die_with_parent(signal.SIGINT))
    lines: list[tuple[float, str]] = []
    other: list[str] = []
    try:
        for raw in proc.stderr:                 # the progress lines, as they come
            m = PROGRESS.match(raw.rstrip("\n"))
            if m:
                lines.append((float(m.group(1)), m.group(2)))
            else:
                other.append(raw.rstrip("\n"))
        proc.wait()
        summary_file.seek(0)
        stdout = summary_file.read()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        summary_file.close()
    wall = time.monotonic() - t0
    try:
        s = json.loads(stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        return {"system": system, "seed": seed, "load": load, "passed": False,
                "outcome": f"no summary (exit {proc.returncode})", "process_wall_s": wall,
                "log_dir": str(logs),
                "stderr_tail": other[-20:], **progress_figures(lines)}
    passed = proc.returncode == 0 and bool(s.get("goal_reached")) \
        and bool(s.get("every_executed_plan_verified"))
    return {"system": system, "seed": seed, "load": load, "passed": passed,
            "outcome": s["outcome"], "wall_time_s": round(float(s["wall_time_s"]), 2),
            "process_wall_s": round(wall, 2), "sim_time_s": s.get("sim_time_s"),
            "time_to_first_plan_s": s.get("time_to_first_plan_s"),
            "executed_plans": s.get("executed_plans"), "infeasible_runs": s.get("infeasible_runs"),
            "stops_after_start": s.get("stops_after_start"),
            "every_executed_plan_verified": s.get("every_executed_plan_verified"),
            "diagnosis": s.get("diagnosis", []), "log_dir": s.get("log_dir"),
            "progress_lines": len(lines), **progress_figures(lines)}


def _fmt(v: object, spec: str = ".1f") -> str:
    return "n/a" if v is None else format(v, spec)


def plot(rows: list[dict], path: Path) -> None:
    # local: matplotlib (only for the picture)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({(r["system"], r["seed"]) for r in rows})
    by = {(r["system"], r["seed"], r["load"]): r for r in rows}
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.2))
    width = 0.38
    for j, (load, colour) in enumerate((("unloaded", "tab:blue"), ("loaded", "tab:red"))):
        xs = [i + (j - 0.5) * width for i in range(len(keys))]
        walls = [by.get((s, k, load), {}).get("wall_time_s") or 0.0 for s, k in keys]
        a.bar(xs, walls, width, color=colour, label=load)
        for x, (s, k) in zip(xs, keys):
            r = by.get((s, k, load))
            if r is not None and not r["passed"]:
                a.text(x, (r.get("wall_time_s") or 0.0) + 1, "FAIL", ha="center", color=colour)
        silent = [by.get((s, k, load), {}).get("silent_after_up_s") or 0.0 for s, k in keys]
        b.bar(xs, silent, width, color=colour, label=load)
    for ax in (a, b):
        ax.set_xticks(range(len(keys)), [f"{s}\nseed {k}" for s, k in keys])
    b.axhline(TALK_WITHIN, color="k", ls="--", lw=1, label=f"{TALK_WITHIN:g} s")
    a.set_ylabel("wall time to the goal [s]")
    a.set_title("demo wall time, unloaded vs. busy loops on every core")
    b.set_ylabel("last node up -> next progress line [s]")
    b.set_title("silence after the nodes are up")
    a.legend(loc="upper left", fontsize=8)
    b.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--systems", nargs="+", default=["car", "hovercraft"],
                    choices=("car", "hovercraft"), help="robots (default: car hovercraft)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                    help="the true robot's seeds (default: 0 1 2)")
    ap.add_argument("--busy", type=int, default=2,
                    help="busy-loop processes beside each loaded run, one per core "
                         "(default: 2)")
    ap.add_argument("--timeout", type=float, default=600.0,
                    help="each demo's wall-clock limit [s] (default: 600)")
    ap.add_argument("--domain-id", type=int, default=162, help="ROS_DOMAIN_ID (default: 162)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"),
                    help="directory of demo_under_load.json and .png")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_exit)
    print(f"demo_under_load: {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f} before the first run; the unloaded runs share the "
          f"machine with whatever else runs (not an idle baseline)", flush=True)
    rows: list[dict] = []
    header = (f"{'system':<11}{'seed':>5}  {'load':<9}{'outcome':<14}{'wall s':>8}"
              f"{'slowdown':>10}{'1st plan s':>11}{'nodes up s':>11}{'silent s':>9}{'longest s':>10}  "
              f"load avg  next line after the nodes were up")
    print(header, flush=True)
    for system in args.systems:
        for seed in args.seeds:
            base = None
            for load in ("unloaded", "loaded"):
                with busy_loops(args.busy if load == "loaded" else 0) as cores:
                    row = run_demo_process(system, seed, args, load)
                    row["busy_cores"] = cores
                    row["load_average_1min"] = round(os.getloadavg()[0], 1)
                if load == "unloaded":
                    base = row
                elif base is not None and base.get("wall_time_s") and row.get("wall_time_s"):
                    row["slowdown"] = round(row["wall_time_s"] / base["wall_time_s"], 2)
                rows.append(row)
                print(f"{system:<11}{seed:>5}  {load:<9}"
                      f"{row['outcome'] + ('' if row['passed'] else ' FAIL'):<14}"
                      f"{_fmt(row.get('wall_time_s')):>8}"
                      f"{_fmt(row.get('slowdown'), '.2f') + 'x' if row.get('slowdown') else '':>10}"
                      f"{_fmt(row.get('time_to_first_plan_s')):>11}"
                      f"{_fmt(row.get('nodes_up_s')):>11}{_fmt(row.get('silent_after_up_s')):>9}"
                      f"{_fmt(row.get('longest_silence_s')):>10}"
                      f"  {row['load_average_1min']:>8.1f}  {row.get('first_line_after_up') or ''}",
                      flush=True)
                for line in row.get("diagnosis") or []:
                    print(f"    diagnosis: {line}", flush=True)
                (out / "demo_under_load.json").write_text(json.dumps(
                    {"busy_loops": args.busy, "timeout_s": args.timeout, "runs": rows},
                    indent=1) + "\n")
    plot(rows, out / "demo_under_load.png")
    passed = sum(r["passed"] for r in rows)
    silent = [r["silent_after_up_s"] for r in rows if r.get("silent_after_up_s") is not None]
    talked = sum(s <= TALK_WITHIN for s in silent)
    slow = sorted(r["slowdown"] for r in rows if r.get("slowdown"))
    print(f"{passed}/{len(rows)} runs reached the goal on verified plans "
          f"({sum(r['passed'] for r in rows if r['load'] == 'loaded')}/"
          f"{sum(r['load'] == 'loaded' for r in rows)} with {args.busy} busy loops); slowdown "
          f"median {_fmt(slow[len(slow) // 2] if slow else None, '.2f')}x (range "
          f"{_fmt(slow[0] if slow else None, '.2f')}-{_fmt(slow[-1] if slow else None, '.2f')}x); "
          f"first progress line within {TALK_WITHIN:g} s of the nodes being up in "
          f"{talked}/{len(rows)} runs (max {_fmt(max(silent) if silent else None, '.2f')} s); "
          f"{out / 'demo_under_load.png'}", flush=True)
    return 0 if passed == len(rows) and talked == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
