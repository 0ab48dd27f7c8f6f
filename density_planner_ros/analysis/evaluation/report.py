"""The evaluation's outcomes and report: one method on one environment
(:class:`MethodOutcome`), the per-method summary, its table and Fig. 8 style plot, the JSON
written and read back (:class:`EvaluationReport`, :func:`write_outputs`).
"""
from __future__ import annotations

import json
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from density_planner_ros.analysis.evaluation.config import (DEFAULT_FAMILY, EnvironmentSpec,
                                                            EvaluationSettings,
                                                            load_evaluation_config,
                                                            runs_algorithm_1)
from density_planner_ros.analysis.evaluation.environments import Environment
from density_planner_ros.analysis.figures import save_figure
from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.model.defaults import DEFAULT_THRESHOLD
from density_planner_ros.core.planning.replan_settings import PerturbationSearch
from density_planner_ros.core.risk.ground_truth import SequentialTruth
from density_planner_ros.core.risk.result import mean_rate_interval
from density_planner_ros.core.world.geometry import Obstacle

#: A collision probability at or below this counts as "safe" in the summary.
SAFE_COLLISION = DEFAULT_THRESHOLD


@dataclass
class MethodOutcome:
    """One method on one environment."""

    method: str
    feasible: bool
    reason: str
    plan_time_s: float
    controls: np.ndarray | None = None
    collision_probability: float | None = None
    estimated_risk: float | None = None
    time_to_first_safe_s: float | None = None
    perturbed: list[int] = field(default_factory=list)
    nlp_calls: int = 0
    risk_calls: int = 0
    ground_truth_time_s: float = 0.0
    #: the truth's rollouts and collisions (None: a report from before the sequential
    #: truth, where every feasible plan got the settings' ``rollouts``)
    rollouts: int | None = None
    collisions: int | None = None
    #: the truth's interval against the threshold: above, below or undecided
    truth_decision: str | None = None

    def set_truth(self, truth: SequentialTruth) -> None:
        """Record a plan's true-system measurement."""
        self.collision_probability = truth.collision_probability
        self.ground_truth_time_s = truth.compute_time_s
        self.rollouts, self.collisions = truth.rollouts, truth.collisions
        self.truth_decision = truth.decision

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "feasible": self.feasible, "reason": self.reason,
                "plan_time_s": self.plan_time_s,
                "controls": None if self.controls is None else self.controls.tolist(),
                "collision_probability": self.collision_probability,
                "estimated_risk": self.estimated_risk,
                "time_to_first_safe_s": self.time_to_first_safe_s,
                "perturbed": list(self.perturbed), "nlp_calls": self.nlp_calls,
                "risk_calls": self.risk_calls, "ground_truth_time_s": self.ground_truth_time_s,
                "rollouts": self.rollouts, "collisions": self.collisions,
                "truth_decision": self.truth_decision}


def _median(values: Sequence[float]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(statistics.median(vals)) if vals else None


@dataclass
class EvaluationReport:
    """All outcomes of one evaluation run and their per-method summary."""

    system: str
    seed: int
    settings: EvaluationSettings
    spec: EnvironmentSpec
    environments: list[Environment]
    outcomes: list[dict[str, MethodOutcome]]
    attempts: int
    wall_time_s: float

    def summary(self, method: str) -> dict[str, Any]:
        rows = [o[method] for o in self.outcomes]
        feas = [r for r in rows if r.feasible]
        measured = [r for r in feas if r.collision_probability is not None]
        probs = [r.collision_probability for r in measured]
        # (collisions, rollouts) per measured plan; a report without them gave every plan
        # the settings' rollouts
        counts = [(r.collisions, r.rollouts) if r.rollouts is not None else
                  (int(round(r.collision_probability * self.settings.rollouts)),
                   self.settings.rollouts) for r in measured]
        collisions = int(sum(k for k, _ in counts))
        trials = int(sum(t for _, t in counts))
        n = len(rows)
        out: dict[str, Any] = {
            "feasibility": (len(feas) / n) if n else 0.0,
            # the mean of the plans' rates with its interval (mean_rate_interval: the pooled
            # rate's Clopper-Pearson interval when every plan got the same rollouts)
            "collision_probability": float(np.mean(probs)) if probs else None,
            "collisions": collisions, "rollouts_pooled": trials,
            "collision_interval_95": list(mean_rate_interval(
                [k for k, _ in counts], [t for _, t in counts])) if counts else None,
            "plans_above_threshold": sum(r.truth_decision == "above" for r in measured),
            "plans_below_threshold": sum(r.truth_decision == "below" for r in measured),
            "median_plan_time_s": _median([r.plan_time_s for r in rows]),
            "feasible_envs": len(feas),
            "max_collision_probability": float(np.max(probs)) if probs else None,
            "safe_plans": int(sum(p <= SAFE_COLLISION for p in probs)),
        }
        if runs_algorithm_1(method):
            out["median_time_to_first_safe_s"] = _median(
                [r.time_to_first_safe_s for r in rows])
            out["repaired_envs"] = int(sum(r.feasible and bool(r.perturbed) for r in rows))
            out["median_risk_calls"] = _median([float(r.risk_calls) for r in rows])
            out["median_nlp_calls"] = _median([float(r.nlp_calls) for r in rows])
        return out

    def to_dict(self, details: bool = True) -> dict[str, Any]:
        s = self.settings
        out: dict[str, Any] = {
            "system": self.system, "family": self.spec.family,
            "envs": len(self.environments), "seed": self.seed,
            "held_out": s.held_out(self.seed), "tuning_seeds": list(s.tuning_seeds),
            "report_seed": s.report_seed,
            "methods": {m: self.summary(m) for m in s.methods},
            "rollouts": s.rollouts, "threshold": s.threshold, "budget": s.budget,
            "estimator": s.estimator, "samples": s.samples, "flow": s.flow,
            "search": s.search.to_dict(),
            "replan_inflate": s.replan_inflate, "max_nlp_calls": s.max_nlp_calls,
            "truth_looks": list(s.looks()), "truth_min_collisions": s.truth_min_collisions,
            "attempts": self.attempts,
            "requested_envs": s.envs, "wall_time_s": self.wall_time_s,
        }
        if details:
            out["environments"] = [
                {**env.to_dict(), "outcomes": {m: o.to_dict() for m, o in outs.items()}}
                for env, outs in zip(self.environments, self.outcomes)]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], config_path: str | Path | None = None
                  ) -> "EvaluationReport":
        """A report written by :meth:`to_dict` (``details=True``), to render its table and
        plot again without re-running it; the settings it was run with come from the file,
        the environment spec from the evaluation config."""
        try:
            system = str(data["system"])
            _, spec, settings = load_evaluation_config(
                system, config_path, family=str(data.get("family", DEFAULT_FAMILY)),
                envs=int(data["requested_envs"]),
                rollouts=int(data["rollouts"]), methods=tuple(data["methods"]),
                threshold=float(data["threshold"]), budget=str(data["budget"]),
                estimator=str(data["estimator"]), samples=int(data["samples"]),
                flow=str(data["flow"]), search=PerturbationSearch(**data["search"]),
                replan_inflate=float(data["replan_inflate"]),
                max_nlp_calls=int(data["max_nlp_calls"]),
                # reports written before the seed split carry neither: the config's apply
                tuning_seeds=(tuple(int(x) for x in data["tuning_seeds"])
                              if "tuning_seeds" in data else None),
                report_seed=int(data["report_seed"]) if "report_seed" in data else None,
                # a report from before the sequential truth: one look, every rollout
                truth_looks=tuple(int(x) for x in data.get("truth_looks", ())),
                truth_min_collisions=int(data.get("truth_min_collisions", 0)))
            envs, outcomes = [], []
            for e in data["environments"]:
                envs.append(Environment(int(e["index"]), int(e["attempt"]),
                                        np.asarray(e["start"], float),
                                        np.asarray(e["goal"], float),
                                        tuple(Obstacle.from_dict(o) for o in e["obstacles"])))
                outs = {m: MethodOutcome(**{
                    **o, "controls": None if o["controls"] is None
                    else np.asarray(o["controls"], float)}) for m, o in e["outcomes"].items()}
                for o in outs.values():
                    for name in ("plan_time_s", "collision_probability", "time_to_first_safe_s"):
                        v = getattr(o, name)
                        if v is not None and (isinstance(v, bool)
                                              or not isinstance(v, (int, float))):
                            raise ValueError(f"{o.method}: {name} is not a number: {v!r}")
                outcomes.append(outs)
            return cls(system, int(data["seed"]), settings, spec, envs, outcomes,
                       int(data["attempts"]), float(data["wall_time_s"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"not an evaluation report written with details: "
                              f"{type(exc).__name__}: {exc}") from exc

    def truth_rule(self) -> str:
        """How many true-system rollouts each feasible plan got, in words."""
        looks = self.settings.looks()
        if len(looks) == 1:
            return f"{looks[0]} true-system rollouts per feasible plan"
        return (f"true-system rollouts per feasible plan stopped at the first of "
                f"{', '.join(map(str, looks))} where the Clopper-Pearson interval (at "
                f"{100 - 5 / len(looks):.4g} %, Bonferroni over the looks) is decided "
                f"against gamma {self.settings.threshold:g} (above it only after "
                f"{self.settings.truth_min_collisions} collisions)")

    def table(self) -> str:
        """The per-method table (Markdown)."""
        held = ("held out: no setting was chosen on these environments"
                if self.settings.held_out(self.seed) else
                "a tuning seed: the settings were chosen on these environments, not held out")
        lines = [f"{self.system}, {self.spec.family} family: {len(self.environments)} "
                 f"environments (seed {self.seed}, {held}), {self.truth_rule()}",
                 "",
                 "| method | feasibility | mean collision probability [95 %] "
                 "| collisions / rollouts | max | median plan time [s] |",
                 "|---|---|---|---|---|---|"]
        for m in self.settings.methods:
            s = self.summary(m)
            cp = s["collision_probability"]
            mx = s["max_collision_probability"]
            ci = s["collision_interval_95"]
            lines.append(f"| {m} | {s['feasibility']:.2f} | "
                         f"{'n/a' if cp is None else f'{cp:.2e} [{ci[0]:.1e}, {ci[1]:.1e}]'} | "
                         f"{s['collisions']} / {s['rollouts_pooled']:.1e} | "
                         f"{'n/a' if mx is None else f'{mx:.2e}'} | "
                         f"{s['median_plan_time_s']:.2f} |")
        for m in ("ours", "reach"):
            if m in self.settings.methods:
                t = self.summary(m).get("median_time_to_first_safe_s")
                if t is not None:
                    lines.append(f"\n{m}: median time from an unsafe plan to a verified "
                                 f"segment {t:.2f} s")
        return "\n".join(lines)

    def plot(self, path: str | Path) -> Path:
        """Fig. 8 style: feasibility and collision probability per method (PNG)."""
        import matplotlib                 # local: matplotlib, only for the figure
        matplotlib.use("Agg")
        # local: matplotlib
        import matplotlib.pyplot as plt
        methods = list(self.settings.methods)
        sums = [self.summary(m) for m in methods]
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
        x = np.arange(len(methods))
        feas = [s["feasibility"] for s in sums]
        a.bar(x, feas, color="tab:blue")
        for xi, v in zip(x, feas):
            a.text(xi, v + 0.01, f"{v:.2f}", ha="center", va="bottom", fontsize=8)
        a.set_xticks(x, methods)
        a.set_ylim(0, 1.12)
        a.set_ylabel("feasibility")
        a.set_title(f"{self.system} ({self.spec.family}): feasibility")
        cps = [s["collision_probability"] for s in sums]
        positive = [c for c in cps if c]
        # a mean of zero has no bar on the log axis; it is labelled "0" at the bottom
        floor = min([0.3 / self.settings.rollouts] + [c / 3 for c in positive])
        b.bar(x, [c or 0.0 for c in cps], color="tab:red")
        # the mean rate's 95 % interval (from the floor when it starts at 0)
        for xi, s, c in zip(x, sums, cps):
            if s["collision_interval_95"] is not None:
                lo, hi = s["collision_interval_95"]
                b.plot([xi, xi], [max(lo, floor), hi], color="k", lw=1.2)
                b.plot([xi - 0.12, xi + 0.12], [hi, hi], color="k", lw=1.2)
        b.set_yscale("log")
        b.set_ylim(floor, 2.0)
        b.axhline(self.settings.threshold, color="k", ls="--", lw=0.8)
        b.text(len(methods) - 0.5, self.settings.threshold * 1.15,
               f"gamma {self.settings.threshold:g}", ha="right", va="bottom", fontsize=7)
        for xi, c in zip(x, cps):
            label = "n/a" if c is None else ("0" if c == 0 else f"{c:.1e}")
            b.text(xi, (c if c else floor) * 1.3, label, ha="center", va="bottom", fontsize=8)
        b.set_xticks(x, methods)
        b.set_ylabel("mean collision probability (95 % interval)")
        b.set_title(f"{self.system}: safety (<= {self.settings.rollouts} rollouts per plan)")
        fig.tight_layout()
        return save_figure(fig, path, dpi=120)



def without_times(d: Any) -> Any:
    """A report's ``to_dict()`` without its timing fields: what must not depend on how the
    evaluation was run (the number of workers, the machine's load)."""
    if isinstance(d, dict):
        return {k: without_times(v) for k, v in d.items() if "time" not in k}
    if isinstance(d, list):
        return [without_times(v) for v in d]
    return d



def write_outputs(report: EvaluationReport, out_dir: str | Path) -> dict[str, str]:
    """``<system>_evaluation.json`` (every environment and outcome), ``<system>_table.md``
    and ``<system>_fig8.png`` in ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"json": out / f"{report.system}_evaluation.json",
             "table": out / f"{report.system}_table.md",
             "plot": out / f"{report.system}_fig8.png"}
    files["json"].write_text(json.dumps(report.to_dict(details=True), indent=1) + "\n",
                             encoding="utf-8")
    files["table"].write_text(report.table() + "\n", encoding="utf-8")
    report.plot(files["plot"])
    return {k: str(v) for k, v in files.items()}
