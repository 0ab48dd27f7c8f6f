"""The demo's picture: the world and the run in each projection (the hovercraft's top and
side views), the learned reachable set of each executed segment coloured by its density
(:mod:`.segments`), the verified risk bound of each executed segment, and the running risk
bound of the first repair before and after it."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from density_planner_ros.analysis.figures import save_figure
from density_planner_ros.demo.monitor import RunRecord
from density_planner_ros.demo.segments import executed_segments, reachable_sets


def _draw_repairs(ax: Any, a: int, b: int, record: RunRecord, repairs: list[dict],
                  status: dict, L: int) -> None:
    """Each repair: the plan Algorithm 1 started from, its unsafe segment, the repaired
    segments."""
    for k, r in enumerate(repairs):
        before = np.asarray(status.get(r["plan_id"], {}).get("initial_states") or [])
        j = r.get("unsafe_segment_before", -1)
        if before.ndim == 2 and len(before) > 1:
            ax.plot(before[:, a], before[:, b], color="tab:red", lw=1.2, ls="--",
                    label="plan before the repair" if k == 0 else None)
            if 0 <= j and (j + 1) * L < len(before):
                seg = before[j * L:(j + 1) * L + 1]
                ax.plot(seg[:, a], seg[:, b], color="tab:red", lw=3.5, alpha=0.8,
                        label=(f"unsafe segment (bound {r['risk_upper_before']:.1e})"
                               if k == 0 else None))
        after = record.plans.get(r["plan_id"])
        for m, q in enumerate(r.get("perturbed") or []):
            if after is not None and (q + 1) * L < len(after):
                seg = after[q * L:(q + 1) * L + 1]
                ax.plot(seg[:, a], seg[:, b], color="tab:orange", lw=3.5, alpha=0.9,
                        label=(f"repaired segment(s) (bound {r['total_risk_upper']:.1e})"
                               if k == 0 and m == 0 else None))


def _draw_view(ax: Any, view: tuple[int, int, str, str, str], record: RunRecord, world,
               repairs: list[dict], cmap: Any,
               reach: list[tuple[np.ndarray, np.ndarray]]) -> Any:
    """One projection: obstacles, goal, the reachable sets (returned: their scatter, for
    the colour bar), the nominal reference, the verified plans, the repairs, the executed
    path and the start."""
    from matplotlib.patches import Circle   # matplotlib: only when a picture is drawn
    a, b, la, lb, title = view
    path = np.asarray(record.path) if record.path else np.zeros((0, world.config.state_dim))
    status = {s.get("plan_id"): s for s in record.statuses if s.get("plan_id")}
    for i, o in enumerate(world.obstacles):
        ax.add_patch(Circle((o.center[a], o.center[b]), o.radius, color="0.35", alpha=0.6,
                            lw=0, label="obstacle" if i == 0 else None))
    ax.add_patch(Circle((world.goal[a], world.goal[b]), world.goal_tolerance, fill=False,
                        ls="--", color="tab:green", lw=1.5, label="goal region"))
    rho = np.concatenate([r for _, r in reach]) if reach else np.zeros(0)
    dens = None
    for pos, r in reach:
        if len(pos):
            dens = ax.scatter(pos[:, a], pos[:, b], c=r, s=3, cmap="magma_r", lw=0,
                              vmin=float(np.percentile(rho, 2)),
                              vmax=float(np.percentile(rho, 98)), alpha=0.5, zorder=1)
    for ref in list(record.references.values())[:1]:
        ax.plot(ref[:, a], ref[:, b], color="tab:red", lw=1, ls=":",
                label="nominal NLP reference")
    n = max(len(record.plan_order), 1)
    for i, pid in enumerate(record.plan_order):
        st = record.plans[pid]
        ax.plot(st[:, a], st[:, b], color=cmap(i / n), lw=0.9, alpha=0.8,
                label="verified plans" if i == 0 else None)
    _draw_repairs(ax, a, b, record, repairs, status, world.steps_per_segment)
    if len(path):
        ax.plot(path[:, a], path[:, b], color="k", lw=2, label="executed (true robot)")
    ax.plot(world.start[a], world.start[b], "b^", ms=8, label="start (world)")
    ax.set_xlabel(la)
    ax.set_ylabel(lb)
    if title:
        ax.set_title(title, fontsize=10)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    return dens


def _draw_segment_risks(ax: Any, segs: list, world) -> None:
    """The verified bound of each executed segment, in order, against the threshold."""
    thr = float(world.threshold)
    floor = thr * 1e-3
    bounds = [sg.risk_upper for sg in segs]
    k = np.arange(len(segs))
    ax.bar(k, [max(v, floor) if v is not None else floor for v in bounds], 0.6,
           color=["tab:blue" if v is not None and v <= thr else "tab:red" for v in bounds])
    ax.axhline(thr, color="k", ls="--", lw=1, label=f"threshold {thr:g}")
    ax.set_yscale("log")
    ax.set_ylim(floor / 2, max([v for v in bounds if v is not None] + [thr]) * 3)
    ax.set_xticks(k, [str(i + 1) for i in k])
    ax.set_xlabel("executed segment (in order)")
    ax.set_ylabel("verified risk bound")
    ax.set_title("risk per executed segment (its plan's report)", fontsize=9)
    ax.grid(alpha=0.3, which="both", axis="y")
    ax.legend(fontsize=7, loc="upper right")


def _draw_bounds(ax: Any, r: dict, world) -> None:
    """The running risk bound per segment of a repaired plan, before and after the repair,
    against the threshold."""
    thr = float(r.get("threshold") or world.threshold)
    before = [float(v) for v in r.get("prefix_upper_before") or []]
    after = [float(v) for v in r.get("prefix_upper_after") or []]
    floor = thr * 1e-3
    k = np.arange(max(len(before), len(after)))
    if before:
        ax.bar(k[:len(before)] - 0.2, np.maximum(before, floor), 0.4, color="tab:red",
               label="before the repair")
    if after:
        ax.bar(k[:len(after)] + 0.2, np.maximum(after, floor), 0.4, color="tab:orange",
               label="after (verified)")
    ax.axhline(thr, color="k", ls="--", lw=1, label=f"threshold {thr:g}")
    ax.set_yscale("log")
    ax.set_ylim(floor / 2, max(before + after + [thr]) * 3)
    ax.set_xticks(k)
    ax.set_xlabel("segment j")
    ax.set_ylabel("bound of segments 0..j")
    ax.set_title(f"plan {r['plan']}: segment {r['unsafe_segment_before']} unsafe, "
                 f"perturbed {r['perturbed']}", fontsize=9)
    ax.grid(alpha=0.3, which="both", axis="y")
    ax.legend(fontsize=7)


def plot_run(record: RunRecord, world, summary: dict[str, Any], out: str | Path,
             std_scale: float = 0.5) -> Path:
    """The run (module doc): the map in each projection with the reachable sets
    (``std_scale``: the simulator's estimate_std_scale), a compact legend inside it and a
    colour bar for the density; below, the risk per executed segment and the first
    repair's running bound before and after it."""
    import matplotlib   # only when a picture is drawn
    matplotlib.use("Agg")
    # local: matplotlib
    import matplotlib.pyplot as plt

    hover = world.config.position_dim == 3
    views = ([(0, 1, "x [m]", "y [m]", "top view: x-y projection"),
              (0, 2, "x [m]", "z [m]", "side view: x-z projection")] if hover
             else [(0, 1, "x [m]", "y [m]", "")])
    repairs = summary.get("repairs") or []
    fig = plt.figure(figsize=(13 if hover else 10, 9 if hover else 8.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=(3.0, 1.3))
    map_axes = ([fig.add_subplot(grid[0, i]) for i in range(2)] if hover
                else [fig.add_subplot(grid[0, :])])
    segs = executed_segments(record.events, record.plans, record.plan_controls,
                             record.reports, world.steps_per_segment)
    reach = reachable_sets(world, segs, std_scale=std_scale) if segs else []
    cmap = plt.get_cmap("viridis")
    dens = [_draw_view(ax, view, record, world, repairs, cmap, reach)
            for ax, view in zip(map_axes, views)]
    map_axes[0].legend(loc="best", fontsize=7, framealpha=0.85)
    if dens[0] is not None:
        bar = fig.colorbar(dens[0], ax=map_axes, shrink=0.7, pad=0.01)
        bar.set_label("reachable set of each executed segment: log density (learned flow)")
    _draw_segment_risks(fig.add_subplot(grid[1, 0] if repairs else grid[1, :]), segs, world)
    if repairs:
        _draw_bounds(fig.add_subplot(grid[1, 1]), repairs[0], world)
    rep_text = ""
    if repairs:
        r = repairs[0]
        rep_text = (f"; repair: risk bound {r['risk_upper_before']:.1e} -> "
                    f"{r['total_risk_upper']:.1e}")
    fig.suptitle(f"{world.system}: {summary['outcome']}, {summary['plans']} verified plans, "
                 f"min clearance {summary['min_clearance_m'] or math.inf:.2f} m, path "
                 f"{summary['path_length_m']:.2f} m{rep_text}")
    return save_figure(fig, out)
