"""The demo's summary: what the monitor recorded, as one dict (``--json``) and as text."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from density_planner_ros.core.world.geometry import clearance
from density_planner_ros.demo.monitor import RunRecord

#: The keys of a plan's entry that its repair entry repeats.
_REPAIR_KEYS = ("plan_id", "hold_id", "continues", "used_reference", "unsafe_segment_before",
                "risk_before", "risk_upper_before", "prefix_upper_before", "perturbed",
                "total_risk", "total_risk_upper", "nlp_calls", "risk_calls", "time_s",
                "executed")


def _path_figures(record: RunRecord, world, final: dict | None) -> dict[str, Any]:
    """Length, clearance and end point of the executed path (the simulator's final event
    wins where it has a figure)."""
    p = world.config.position_dim
    path = np.asarray([q[:p] for q in record.path]) if record.path else np.zeros((0, p))
    length = float(final["path_length"]) if final and final.get("path_length") is not None else (
        float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))) if len(path) > 1 else 0.0)
    min_clear = (float(np.min(clearance(path, world.obstacles))) if len(path) and world.obstacles
                 else math.inf)
    if final and final.get("min_clearance") is not None:
        min_clear = min(min_clear, float(final["min_clearance"]))
    return {"path_length_m": length,
            "min_clearance_m": min_clear if math.isfinite(min_clear) else None,
            "final_position": path[-1].tolist() if len(path) else None,
            "goal": world.goal.tolist(), "goal_tolerance": world.goal_tolerance,
            "final_goal_distance_m": (float(np.linalg.norm(path[-1] - world.goal))
                                      if len(path) else None)}


def _plans(record: RunRecord, world, executing: list[dict]) -> tuple[list[dict], list[dict]]:
    """Every verified plan with its report and Algorithm 1 status, and the repaired ones."""
    plans = []
    repaired = []
    for i, pid in enumerate(record.plan_order):
        rep = record.reports.get(pid, {})
        st = next((s for s in record.statuses if s.get("plan_id") == pid), {})
        plan = {"plan_id": pid, "segments": int((len(record.plans[pid]) - 1)
                                                // world.steps_per_segment),
                "total_risk": rep.get("total_risk"),
                "total_risk_upper": rep.get("total_risk_upper"), "safe": rep.get("safe"),
                "perturbed": st.get("perturbed", []), "nlp_calls": st.get("nlp_calls"),
                "risk_calls": st.get("risk_calls"), "time_s": st.get("time_s"),
                "hold_id": st.get("hold_id"), "continues": st.get("continues"),
                "used_reference": st.get("used_reference"),
                # the plan Algorithm 1 started from, as first checked (before any repair)
                "risk_before": st.get("initial_total_risk"),
                "risk_upper_before": st.get("initial_total_risk_upper"),
                "prefix_upper_before": st.get("initial_prefix_upper", []),
                "unsafe_segment_before": st.get("first_unsafe_segment", -1),
                "executed": any(e["plan_id"] == pid for e in executing)}
        plans.append(plan)
        if plan["perturbed"]:
            repaired.append({"plan": i + 1, **{k: plan[k] for k in _REPAIR_KEYS},
                             "prefix_upper_after": rep.get("prefix_upper", []),
                             "threshold": st.get("threshold") or world.threshold})
    return plans, repaired


def summarize(record: RunRecord, world, reason: str, wall_s: float) -> dict[str, Any]:
    """The run as one dict: outcome, plans (verified, executed, repaired), real-time
    figures (segment boundaries, lead times, stops) and the executed path."""
    final = next((e for e in record.events if e.get("event") in ("goal_reached", "collision")),
                 None)
    # plans the robot ran: accepted at a hold ("executing") or on the move ("continued")
    executing = [e for e in record.events if e.get("event") in ("executing", "continued")]
    continued = [e for e in executing if e.get("event") == "continued"]
    unverified = [e["plan_id"] for e in executing
                  if not (record.reports.get(e["plan_id"], {}).get("safe")
                          and record.reports[e["plan_id"]]["total_risk"]
                          <= record.reports[e["plan_id"]]["threshold"])]
    plans, repaired = _plans(record, world, executing)
    repairs = sum(len(p["perturbed"] or []) for p in plans)
    infeasible = sum(1 for s in record.statuses if s.get("event") == "infeasible")
    sim_time = final.get("sim_time") if final else (
        record.events[-1].get("sim_time") if record.events else None)
    holds = [e for e in record.events if e.get("event") == "holding"]
    stops = sorted({e.get("hold_id") for e in holds if int(e.get("hold_id", 0)) > 1})
    boundaries = [e for e in record.events if e.get("event") == "segment_done"]
    leads = [float(e["lead_time_s"]) for e in continued if e.get("lead_time_s") is not None]
    return {
        "system": world.system, "outcome": reason,
        "goal_reached": reason == "goal_reached", "collision": reason == "collision",
        "wall_time_s": wall_s, "sim_time_s": sim_time,
        "time_to_first_plan_s": record.first_plan_wall,
        "nodes_started_s": dict(record.started),
        "plans": len(plans), "replans": max(len(executing) - 1, 0),
        "executed_plans": len(executing), "perturbation_repairs": repairs,
        "repaired_plans": len(repaired), "repairs": repaired,
        "infeasible_runs": infeasible, "holds": len({e.get("hold_id") for e in holds}),
        "segment_boundaries": len(boundaries), "continued_on_move": len(continued),
        "stops_after_start": len(stops),
        "median_lead_time_s": float(np.median(leads)) if leads else None,
        "min_lead_time_s": min(leads) if leads else None,
        "every_executed_plan_verified": not unverified, "unverified_executed": unverified,
        "per_plan": plans, **_path_figures(record, world, final),
        "nominal_reference_reports": record.topic_reports,
    }


def summary_text(s: dict[str, Any]) -> str:
    """The summary as the demo prints it."""
    def f(v, fmt=".3g"):
        return "n/a" if v is None else format(v, fmt)
    lines = [
        f"density-planner demo ({s['system']}): {s['outcome'].upper()}",
        f"  wall time {f(s['wall_time_s'], '.1f')} s (first verified plan after "
        f"{f(s['time_to_first_plan_s'], '.1f')} s), simulated time {f(s['sim_time_s'], '.1f')} s",
        f"  plans {s['plans']} verified, {s['executed_plans']} executed, replans {s['replans']} "
        f"(receding horizon), perturbation repairs {s['perturbation_repairs']}, "
        f"infeasible runs {s['infeasible_runs']}",
        f"  real time: {s['segment_boundaries']} segment boundaries, next plan verified "
        f"before {s['continued_on_move']} of them (lead time median "
        f"{f(s['median_lead_time_s'], '.2f')} s, min {f(s['min_lead_time_s'], '.2f')} s), "
        f"{s['stops_after_start']} stop(s) after the start",
        f"  every executed plan verified before execution: "
        f"{'yes' if s['every_executed_plan_verified'] else 'NO ' + str(s['unverified_executed'])}",
    ]
    for i, p in enumerate(s["per_plan"]):
        where = (f"hold {p['hold_id']}" if p.get("hold_id") else
                 "on the move" if p.get("continues") else "")
        before = ""
        if p.get("perturbed") and p.get("risk_upper_before") is not None:
            before = (f"; before the repair {f(p['risk_upper_before'], '.2e')} "
                      f"(segment {p['unsafe_segment_before']} unsafe)")
        lines.append(f"    plan {i + 1} ({where}): {p['segments']} segments, risk "
                     f"{f(p['total_risk'])} (bound {f(p.get('total_risk_upper'), '.2e')}"
                     f"{before}){'' if p['safe'] else ' (NOT SAFE)'}, perturbed "
                     f"{p['perturbed']}, {p['nlp_calls']} NLP + {p['risk_calls']} risk calls "
                     f"in {f(p['time_s'], '.2f')} s{'' if p['executed'] else ', not executed'}")
    for r in s.get("repairs", []):
        src = ("the NLP reference" if r.get("used_reference") else
               "the continued plan" if r.get("continues") else "the NLP plan")
        lines.append(
            f"  repair (plan {r['plan']}): {src} is unsafe from segment "
            f"{r['unsafe_segment_before']} on (risk bound {f(r['risk_upper_before'], '.2e')} > "
            f"threshold {r['threshold']:g}); Algorithm 1 perturbed segment(s) {r['perturbed']} "
            f"and re-planned the rest: bound {f(r['total_risk_upper'], '.2e')} <= "
            f"{r['threshold']:g} ({r['nlp_calls']} NLP + {r['risk_calls']} risk calls, "
            f"{f(r['time_s'], '.2f')} s){'' if r['executed'] else ', not executed'}")
    lines += [
        f"  executed path length {s['path_length_m']:.2f} m, minimum clearance "
        f"{f(s['min_clearance_m'], '.3f')} m",
        f"  final position {np.round(s['final_position'], 3).tolist() if s['final_position'] else 'n/a'}"
        f", {f(s['final_goal_distance_m'])} m from the goal (tolerance {s['goal_tolerance']:g} m)",
        f"  goal reached: {'yes' if s['goal_reached'] else 'no'}; collision: "
        f"{'YES' if s['collision'] else 'no'}",
    ]
    return "\n".join(lines)
