"""Comparing a recomputed plan risk with the online report, and the bag's report."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from density_planner_ros.analysis.bag_eval.reading import bad_events_text
from density_planner_ros.core.world.geometry import Obstacle


def compare(online: Any, valid: bool, risk: float | None, safe: bool, rtol: float,
            atol: float) -> tuple[float | None, float | None, bool | None, bool | None]:
    """(absolute difference, relative difference, numbers agree, same safe/unsafe decision)
    of a recomputed risk and its verdict ``safe`` (the estimator's, decided on its upper
    bound as online) and the online report ``online`` (None: no report).

    Two valid numbers agree within ``atol + rtol * max``; an online refusal agrees with a
    recomputation that cannot estimate either; a plan refused online for when it arrived
    (``invalid_kind`` ``stale``) is not compared: a recomputation cannot reproduce the
    timing, so all four are None."""
    if online is not None and online.valid and valid and risk is not None:
        value = float(online.total_risk)
        abs_diff = abs(risk - value)
        rel_diff = abs_diff / max(abs(value), abs(risk), 1e-300) if abs_diff else 0.0
        return (abs_diff, rel_diff, bool(abs_diff <= atol + rtol * max(abs(value), abs(risk))),
                bool(safe == bool(online.safe)))
    if online is not None and not online.valid and str(online.invalid_kind) != "stale":
        return None, None, not valid, not valid    # both say "cannot estimate"
    return None, None, None, None


@dataclass
class PlanEval:
    """One plan of the bag: its online report, the recomputation, their comparison and its
    execution (the JSON report's ``plans`` entries, field by field)."""

    kind: str                       # "safe" | "reference"
    plan_id: int
    t_s: float                      # receive time of the plan, from the bag start
    segments: int
    online_valid: bool | None
    online_risk: float | None
    online_safe: bool | None
    online_estimator: str
    online_samples: int
    threshold: float
    risk: float | None              # recomputed
    valid: bool
    safe: bool
    reason: str
    estimator: str
    flow: str
    samples: int
    seed: int
    compute_time_s: float
    uncertainty_source: str
    initial_std: list[float]
    disturbance_bounds: list[float]
    abs_diff: float | None
    rel_diff: float | None
    agree: bool | None
    same_decision: bool | None
    executed: bool
    executed_segments: int
    executed_min_clearance_m: float | None
    executed_collision: bool
    plan_min_clearance_m: float | None
    online_reports: int = 0
    segment_risks: list[float] = field(default_factory=list)
    online_segment_risks: list[float] = field(default_factory=list)
    states: list[list[float]] = field(default_factory=list, repr=False)


@dataclass
class BagEvaluation:
    """Every plan of a bag compared, and the run's outcome."""

    bag: str
    system: str
    plans: list[PlanEval]
    run: dict[str, Any]
    settings: dict[str, Any]
    wall_time_s: float
    path: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    path_t: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    obstacles: tuple[Obstacle, ...] = ()
    goal: list[float] | None = None
    goal_tolerance: float | None = None
    #: the file: complete, problem (what is wrong with it), messages read, undecodable,
    #: skipped topics (foreign types)
    bag_info: dict[str, Any] = field(default_factory=dict)

    @property
    def all_agree(self) -> bool:
        return all(p.agree for p in self.plans if p.agree is not None)

    @property
    def reproduced(self) -> bool:
        """Every online verdict reproduced, and every certified (safe) plan's number too: a
        /reference_trajectory judged on the topic path used whichever estimate the node held
        when it arrived, which the bag's order pins down only to a message or two, so its
        number may differ slightly where its verdict does not."""
        compared = [p for p in self.plans if p.agree is not None]
        return all(p.same_decision for p in compared) and \
            all(p.agree for p in compared if p.kind == "safe")

    def summary(self) -> dict[str, Any]:
        compared = [p for p in self.plans if p.agree is not None]
        diffs = [p.abs_diff for p in compared if p.abs_diff is not None]
        rels = [p.rel_diff for p in compared if p.rel_diff is not None]
        return {"plans": len(self.plans), "compared": len(compared),
                "agree": sum(1 for p in compared if p.agree),
                "same_decision": sum(1 for p in compared if p.same_decision),
                "all_agree": self.all_agree, "reproduced": self.reproduced,
                "max_abs_diff": max(diffs) if diffs else None,
                "max_rel_diff": max(rels) if rels else None,
                "executed_plans": sum(1 for p in self.plans if p.executed),
                "max_executed_online_risk": max((p.online_risk for p in self.plans
                                                 if p.executed and p.online_risk is not None),
                                                default=None)}

    def to_dict(self, states: bool = False) -> dict[str, Any]:
        plans = []
        for p in self.plans:
            d = asdict(p)
            if not states:
                d.pop("states")
            plans.append(d)
        return {"bag": self.bag, "system": self.system, "settings": self.settings,
                "bag_info": self.bag_info, "run": self.run, "summary": self.summary(),
                "plans": plans, "wall_time_s": self.wall_time_s}

    def table(self) -> str:
        def f(v: Any, fmt: str = ".3e") -> str:
            return "n/a" if v is None else format(v, fmt)
        head = (f"{'#':>3} {'kind':<9} {'plan_id':>16} {'t [s]':>7} {'seg':>3} {'exec':>4} "
                f"{'online risk':>11} {'recomputed':>11} {'rel diff':>9} {'agree':>5} "
                f"{'clearance':>9}")
        lines = [head, "-" * len(head)]
        b = self.bag_info
        if b and (not b.get("complete", True) or b.get("undecodable") or b.get("skipped_topics")
                  or b.get("bad_events")):
            lines.insert(0, f"bag {self.bag}: "
                         + ("complete" if b.get("complete", True) else
                            f"cut short or damaged ({b.get('problem') or 'no valid summary'})")
                         + f"; {b.get('messages_read', 0)} messages read"
                         + (f", {b['undecodable']} undecodable skipped"
                            if b.get("undecodable") else "")
                         + "".join(f"; skipped {t}: {why}"
                                   for t, why in b.get("skipped_topics", {}).items())
                         + (f"; {bad_events_text(b)}" if b.get("bad_events") else ""))
        for i, p in enumerate(self.plans):
            clear = p.executed_min_clearance_m if p.executed else p.plan_min_clearance_m
            lines.append(
                f"{i + 1:>3} {p.kind:<9} {p.plan_id:>16} {p.t_s:>7.2f} {p.segments:>3} "
                f"{(str(p.executed_segments) if p.executed else '-'):>4} "
                f"{f(p.online_risk):>11} {f(p.risk if p.valid else None):>11} "
                f"{f(p.rel_diff, '.1e'):>9} "
                f"{('-' if p.agree is None else 'yes' if p.agree else 'NO'):>5} "
                f"{f(clear, '.3f'):>9}")
        r, s = self.run, self.summary()
        lines += ["", f"run: {r['outcome']}; simulated time {f(r['sim_time_s'], '.1f')} s, bag "
                      f"{r['bag_duration_s']:.1f} s; executed path {r['path_length_m']:.2f} m, "
                      f"min clearance {f(r['min_clearance_m'], '.3f')} m, collision "
                      f"{'YES' if r['collision'] else 'no'}, goal "
                      f"{'reached' if r['goal_reached'] else 'not reached'} (final distance "
                      f"{f(r['final_goal_distance_m'], '.3f')} m)",
                  f"recomputed with {self.settings['estimator'] or 'the online estimator'} "
                  f"({self.settings['samples'] or 'online'} samples, seed "
                  f"{self.settings['seed']}): {s['agree']}/{s['compared']} plans agree with the "
                  f"online risk (rtol {self.settings['rtol']:g}, atol {self.settings['atol']:g}),"
                  f" {s['same_decision']}/{s['compared']} the same safe/unsafe decision; "
                  f"max relative difference {f(s['max_rel_diff'], '.2e')}"]
        return "\n".join(lines)
