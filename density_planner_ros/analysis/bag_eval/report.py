"""The bag evaluation's outputs: the JSON report and the picture of the run."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from density_planner_ros.analysis.figures import save_figure
from density_planner_ros.analysis.bag_eval.comparison import BagEvaluation
from density_planner_ros.core.model.defaults import DEFAULT_THRESHOLD


def plot_evaluation(ev: BagEvaluation, out: str | Path) -> Path:
    """The run with the obstacles and the plans coloured by risk, and the risk over time."""
    # local: matplotlib
    import matplotlib
    matplotlib.use("Agg")
    # local: matplotlib (pyplot once the Agg backend is chosen)
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Circle

    hover = len(ev.goal or []) == 3
    views = [(0, 1, "x [m]", "y [m]")] + ([(0, 2, "x [m]", "z [m]")] if hover else [])
    fig, axes = plt.subplots(1, len(views) + 1, figsize=(6.5 * (len(views) + 1), 5),
                             squeeze=False)
    axes = axes[0]
    risks = [p.risk for p in ev.plans if p.valid and p.risk is not None]
    pos_r = [r for r in risks if r > 0]
    lo = min(pos_r) if pos_r else 1e-8
    hi = max(max(pos_r, default=DEFAULT_THRESHOLD),
             max((p.threshold for p in ev.plans), default=DEFAULT_THRESHOLD))
    norm = LogNorm(vmin=min(lo, hi / 10), vmax=hi)
    cmap = plt.get_cmap("plasma")
    for ax, (a, b, la, lb) in zip(axes[:len(views)], views):
        for o in ev.obstacles:
            ax.add_patch(Circle((o.center[a], o.center[b]), o.radius, color="0.4", alpha=0.6, lw=0))
        if ev.goal is not None:
            ax.add_patch(Circle((ev.goal[a], ev.goal[b]), ev.goal_tolerance or 0.0, fill=False,
                                ls="--", color="tab:green", lw=1.5, label="goal region"))
        for p in ev.plans:
            st = np.asarray(p.states)
            if not len(st):
                continue
            r = p.risk if (p.valid and p.risk is not None) else None
            color = "k" if r is None else cmap(norm(max(r, norm.vmin)))
            ax.plot(st[:, a], st[:, b], color=color, lw=1.6 if p.executed else 0.8,
                    ls="-" if p.kind == "safe" else ":", alpha=0.9)
        if len(ev.path):
            ax.plot(ev.path[:, a], ev.path[:, b], color="tab:blue", lw=2.2,
                    label="executed (true robot, /odom)")
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].plot([], [], color="0.3", ls="-", label="verified plans (/safe_trajectory)")
    axes[0].plot([], [], color="0.3", ls=":", label="nominal NLP plans (/reference_trajectory)")
    axes[0].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=2,
                   frameon=False)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes[len(views) - 1], label="recomputed plan risk")
    ax = axes[-1]
    for kind, marker in (("safe", "o"), ("reference", "s")):
        ps = [p for p in ev.plans if p.kind == kind]
        if not ps:
            continue
        t = [p.t_s for p in ps]
        floor = norm.vmin / 10

        def clip(v):
            return max(v, floor) if v is not None else np.nan
        ax.plot(t, [clip(p.online_risk) for p in ps], marker, mfc="none", ms=8,
                label=f"{kind}: online report")
        ax.plot(t, [clip(p.risk if p.valid else None) for p in ps], marker, ms=3.5,
                label=f"{kind}: recomputed")
    if ev.plans:
        ax.axhline(ev.plans[0].threshold, color="tab:red", ls="--", lw=1, label="threshold")
    if ev.run.get("time_to_outcome_s") is not None:
        ax.axvline(ev.run["time_to_outcome_s"], color="tab:green" if ev.run["goal_reached"]
                   else "tab:red", lw=1, label=ev.run["outcome"])
    ax.set_yscale("log")
    ax.set_xlabel("time since the start of the bag [s]")
    ax.set_ylabel(f"plan collision risk (0 drawn at {norm.vmin / 10:.0e})")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    s = ev.summary()
    mc = ev.run["min_clearance_m"]
    fig.suptitle(f"{Path(ev.bag).name} ({ev.system}): {ev.run['outcome']}, {s['plans']} plans, "
                 f"{s['agree']}/{s['compared']} recomputed risks agree; min clearance "
                 f"{mc if mc is not None else float('nan'):.3f} m")
    fig.tight_layout()
    return save_figure(fig, out, dpi=100)


def write_outputs(ev: BagEvaluation, out_dir: str | Path) -> dict[str, str]:
    """``<bag stem>_eval.json`` and ``<bag stem>_eval.png`` in ``out_dir``; their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(ev.bag).stem
    js = out / f"{stem}_eval.json"
    js.write_text(json.dumps(ev.to_dict(), indent=1, default=_json_default) + "\n")
    png = plot_evaluation(ev, out / f"{stem}_eval.png")
    return {"json": str(js), "png": str(png)}


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)
