"""The demo's picture: the world and the run in each projection, and the running risk
bound of the first repair before and after it."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from density_planner_ros.analysis.figures import save_figure
from density_planner_ros.demo.monitor import RunRecord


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


def _draw_view(ax: Any, view: tuple[int, int, str, str], record: RunRecord, world,
               repairs: list[dict], cmap: Any) -> None:
    """One projection: obstacles, goal, the nominal reference, the verified plans, the
    repairs, the executed path and the start."""
    from matplotlib.patches import Circle   # matplotlib: only when a picture is drawn
    a, b, la, lb = view
    path = np.asarray(record.path) if record.path else np.zeros((0, world.config.state_dim))
    status = {s.get("plan_id"): s for s in record.statuses if s.get("plan_id")}
    for o in world.obstacles:
        ax.add_patch(Circle((o.center[a], o.center[b]), o.radius, color="0.35", alpha=0.6,
                            lw=0))
    ax.add_patch(Circle((world.goal[a], world.goal[b]), world.goal_tolerance, fill=False,
                        ls="--", color="tab:green", lw=1.5, label="goal region"))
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
        ax.plot(path[0, a], path[0, b], "ko", ms=5)
    ax.plot(world.start[a], world.start[b], "b^", ms=8, label="start")
    ax.set_xlabel(la)
    ax.set_ylabel(lb)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)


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
    ax.set_ylabel("upper bound of the risk of segments 0..j")
    ax.set_title(f"plan {r['plan']}: segment {r['unsafe_segment_before']} unsafe, "
                 f"perturbed {r['perturbed']}", fontsize=9)
    ax.grid(alpha=0.3, which="both", axis="y")
    ax.legend(fontsize=7)


def plot_run(record: RunRecord, world, summary: dict[str, Any], out: str | Path) -> Path:
    """The run: obstacles, goal, the nominal reference, the verified plans, the executed
    path; for each repair the plan Algorithm 1 started from with its unsafe segment and
    the repaired segments; and, beside it, the running risk bound per segment before and
    after the first repair against the threshold."""
    import matplotlib   # only when a picture is drawn
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hover = world.config.position_dim == 3
    views = [(0, 1, "x [m]", "y [m]")] + ([(0, 2, "x [m]", "z [m]")] if hover else [])
    repairs = summary.get("repairs") or []
    fig, axes = plt.subplots(1, len(views) + (1 if repairs else 0),
                             figsize=(6.5 * (len(views) + (1 if repairs else 0)), 5),
                             squeeze=False)
    cmap = plt.get_cmap("viridis")
    for ax, view in zip(axes[0], views):
        _draw_view(ax, view, record, world, repairs, cmap)
    if repairs:
        _draw_bounds(axes[0][-1], repairs[0], world)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize=8,
               frameon=False)
    rep_text = ""
    if repairs:
        r = repairs[0]
        rep_text = (f"; repair: risk bound {r['risk_upper_before']:.1e} -> "
                    f"{r['total_risk_upper']:.1e}")
    fig.suptitle(f"{world.system}: {summary['outcome']}, {summary['plans']} verified plans, "
                 f"min clearance {summary['min_clearance_m'] or math.inf:.2f} m, path "
                 f"{summary['path_length_m']:.2f} m{rep_text}")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return save_figure(fig, out)
