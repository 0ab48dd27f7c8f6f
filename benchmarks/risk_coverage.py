"""Risk you can trust: the default estimator against true-system ground truth on
rare-event cases, with its upper bound's coverage and the safe verdict.

    python benchmarks/risk_coverage.py [--suite rare|grid] [--seeds 30] [--first-seed 0]
        [--samples 1000]
        [--flow network|exact] [--estimator importance] [--model-margin auto]
        [--cases '*.yaml'] [--out benchmarks/results] [--fresh-truth] [--truth-only]
        [--record-truth]

The cases are benchmarks/cases/*.yaml (scenario files, density_planner_ros/core/world/scenario.py):
rare-event plans of both systems with Eq. 3 risks from about 1e-5 to 1e-2 (obstacles met
early, where the initial error is still large and the colliding initial states lie on the
rim of the support; obstacles reached only in the second segment, where the spread is set
by the disturbances and the contracted initial error; two obstacles) and unreachable ones
(probability exactly 0, obstacles within a metre of the route).

``--suite grid`` takes benchmarks/cases/grid/*.yaml instead: nav_msgs/Path-style
``path:`` scenarios on the shipped office occupancy map (config/maps/office.yaml), with and
without pose stamps -- a doorway passed off its centre, a corridor along its wall, a corner
cut into a doorway, one unreachable route -- checked against the grid with a 0.15 m
footprint. Its truth is the same true-system Monte Carlo against the same exact grid
predicate, sized the same way but capped at :data:`GRID_TRUTH_MAXIMUM` rollouts (each
rollout is checked against the grid at every step: 10^6 take about 100 s); the outputs
are grid_coverage.json / .png. A case's key includes the bytes of its map and image.

Ground truth: true-system Monte Carlo (``sized_ground_truth``, seed 2026) with at least
10^6 rollouts, >= 200 / p of them and a standard error of at most 5 % (at most 2 * 10^7).
It depends only on the case and the system config, so it is cached in
benchmarks/results/risk_coverage_truth.json, keyed by the sha256 of the case file up to
its informational ``ground_truth:`` record (written there by ``--record-truth``; recording
does not change the key) and checked against the sha256 of config/<system>.yaml;
``--fresh-truth`` recomputes it. Computing it took 52 min on one core (1.24 * 10^8 rollouts;
the cases near 1e-5 need 2 * 10^7 each, 6-10 min); the estimates then take seconds.

Estimates: ``--estimator`` (default importance, 1,000 samples, model_margin 'auto') on the
``--flow`` model (default the learned network; ``exact`` is the closed loop without model
error) over seeds ``--first-seed`` (0) .. +``--seeds`` (30) - 1; the settings were tuned on
seeds 100-109, none of the reported ones. Thirty seeds, not ten: the mean of ten estimates
whose weights are heavy-tailed moves by 0.05-0.1 between seed sets, the width of the
accuracy band's margin. Per case: the truth (standard error, Clopper-Pearson
interval of the touch probability), mean estimate / truth and its range over seeds, the
fraction of seeds whose ``total_risk_upper`` is at least the truth, mean collision
probability / truth's, median compute time, whether the estimate is exactly 0 where the
truth is 0, and how often the verdict was ``safe`` (a false safe: safe while the truth's
upper bound, total_risk + 1.645 standard errors, exceeds the threshold). Targets: mean ratio
in [0.9, 2.5], >= 95 % of the (case, seed) pairs with upper >= truth (pairs of cases with
truth > 0 and a valid estimate), exact zeros, no false safe. Invalid estimates (e.g. no
calibrated margin in the checkpoint) are counted apart and left out of the ratios.

Prints a markdown table and the summary, writes risk_coverage.json and risk_coverage.png
(estimate / truth per seed and its mean, upper / truth; coverage per case) to ``--out``;
another estimator or flow than importance / network adds ``_<estimator>_<flow>`` to the
file names.
"""
from __future__ import annotations

import argparse
import fnmatch
import hashlib
import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)
from density_planner_ros.analysis.benchmarking import sized_ground_truth  # noqa: E402
from tqdm import tqdm  # noqa: E402

import density_planner_ros  # noqa: E402
from density_planner_ros.core.density.flow import FLOWS, make_flow  # noqa: E402
from density_planner_ros.core.model.config import load_system_config  # noqa: E402
from density_planner_ros.core.risk import ESTIMATORS, make_estimator  # noqa: E402
from density_planner_ros.core.world.scenario import load_scenario  # noqa: E402

HERE = Path(__file__).resolve().parent
SUITES = {"rare": HERE / "cases", "grid": HERE / "cases" / "grid"}
#: the grid suite's truth is capped lower (a grid check per step and rollout)
GRID_TRUTH_MAXIMUM = 4_000_000
TRUTH_CACHE = HERE / "results" / "risk_coverage_truth.json"
#: ground truth sizing (sized_ground_truth)
TRUTH_SEED, TRUTH_MINIMUM, TRUTH_REL_SE = 2026, 1_000_000, 0.05
#: one-sided 95 % normal quantile of the truth's upper bound
Z95 = 1.645
#: targets
RATIO_BAND = (0.9, 2.5)
COVERAGE_TARGET = 0.95
#: the core files the true-system simulation depends on (a change is reported, not acted on)
TRUTH_CODE = ("core/risk/ground_truth.py", "core/model/systems.py", "core/model/uncertainty.py",
              "core/world/occupancy.py", "core/world/path_reference.py")
RECORD_KEY = "ground_truth:"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def case_key(path: Path) -> str:
    """sha256 of the case file up to its ``ground_truth:`` record (informational, last),
    and of its map (the map_server YAML and its image) when it has one."""
    import yaml
    text = case_text(path)
    data = yaml.safe_load(text)
    extra = b""
    if isinstance(data, dict) and isinstance(data.get("map"), str):
        map_file = path.parent / data["map"]
        image = yaml.safe_load(map_file.read_text(encoding="utf-8"))["image"]
        extra = map_file.read_bytes() + (map_file.parent / image).read_bytes()
    return sha256(text.encode() + extra)


def case_text(path: Path) -> str:
    """The case file without its ``ground_truth:`` record (which must come last)."""
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    for k, line in enumerate(lines):
        if line.startswith(RECORD_KEY):
            return "".join(lines[:k])
    return "".join(lines)


#: The robot's settings a true-system rollout depends on (not its networks, training box,
#: provenance or where its file lives): a truth stays valid while these are unchanged.
TRUTH_CONFIG = ("system", "dt", "horizon", "gains", "control_low", "control_high",
                "initial_std", "disturbance_bounds", "truncation_sigma", "kinematics",
                "controller", "footprint_radius", "initial_model", "disturbance_model",
                "identified")


def config_key(system: str) -> str:
    """sha256 of the robot's :data:`TRUTH_CONFIG` settings (canonical JSON)."""
    config = load_system_config(system)
    fields = {name: getattr(config, name) for name in TRUTH_CONFIG}
    return sha256(json.dumps(fields, sort_keys=True, default=repr).encode())


def code_key() -> str:
    root = Path(density_planner_ros.__file__).resolve().parent
    h = hashlib.sha256()
    for rel in TRUTH_CODE:
        f = root / rel
        h.update(f.read_bytes() if f.is_file() else b"")
    return h.hexdigest()


def compute_truth(sc) -> dict:
    """Ground truth of one case as a JSON-able record."""
    t0 = time.perf_counter()
    cap = {"maximum": GRID_TRUTH_MAXIMUM} if sc.occupancy is not None else {}
    gt = sized_ground_truth(sc, seed=TRUTH_SEED, minimum=TRUTH_MINIMUM, rel_se=TRUTH_REL_SE,
                            **cap)
    wall = time.perf_counter() - t0
    d = gt.to_dict()
    lo, hi = gt.collision_interval()
    return {"rollouts": gt.rollouts, "total_risk": gt.total_risk,
            "standard_error": gt.standard_error(),
            "total_risk_upper": gt.total_risk + Z95 * gt.standard_error(),
            "collision_probability": gt.collision_probability, "collisions": gt.collisions,
            "collision_interval_95": [lo, hi],
            "segment_risks": [s["risk"] for s in d["segments"]],
            "segment_std_errors": [s["std_error"] for s in d["segments"]],
            "segment_collision_probabilities": [s["collision_probability"] for s in d["segments"]],
            "per_step": [s["per_step"] for s in d["segments"]],
            "wall_time_s": wall}


def load_cache(path: Path) -> dict:
    if path.is_file():
        return json.loads(path.read_text())
    return {"about": "risk_coverage.py ground truth: true-system Monte Carlo per case, keyed "
                     "by the sha256 of the case file up to its ground_truth: record",
            "cases": {}}


def truths(files: list[Path], cache_path: Path, fresh: bool) -> tuple[dict, dict]:
    """(truth per file name, timing) from the cache or computed (cached after each case)."""
    cache = load_cache(cache_path)
    code = code_key()
    out, computed, reused, wall = {}, [], [], 0.0
    for f in tqdm(files, desc="ground truth", unit="case"):
        sc = load_scenario(f)
        key = case_key(f)
        entry = cache["cases"].get(key)
        ok = (entry is not None and not fresh and entry.get("config_sha256") == config_key(sc.system)
              and (entry.get("seed"), entry.get("minimum"), entry.get("rel_se"))
              == (TRUTH_SEED, TRUTH_MINIMUM, TRUTH_REL_SE))
        if ok:
            if entry.get("code_sha256") != code:
                tqdm.write(f"note: the truth of {f.name} was computed with other versions of "
                           f"{', '.join(TRUTH_CODE)}; --fresh-truth recomputes it")
            reused.append(f.name)
        else:
            entry = {"case": f.name, "seed": TRUTH_SEED, "minimum": TRUTH_MINIMUM,
                     "rel_se": TRUTH_REL_SE, "config_sha256": config_key(sc.system),
                     "code_sha256": code, **compute_truth(sc)}
            for old in [k for k, v in cache["cases"].items() if v.get("case") == f.name]:
                del cache["cases"][old]             # superseded: the case file changed
            cache["cases"][key] = entry
            cache_path.parent.mkdir(parents=True, exist_ok=True)
            cache_path.write_text(json.dumps(cache, indent=1))
            computed.append(f.name)
            wall += entry["wall_time_s"]
            tqdm.write(f"truth {f.name}: {entry['total_risk']:.3e} +- {entry['standard_error']:.1e} "
                       f"({entry['rollouts']:.0e} rollouts, {entry['wall_time_s'] / 60:.1f} min)")
        out[f.name] = entry
    return out, {"computed": computed, "reused": reused, "computed_wall_time_s": wall}


def record_truth(files: list[Path], truth: dict) -> None:
    """Write each case's truth into its ``ground_truth:`` record (replacing an old one)."""
    for f in files:
        t = truth[f.name]
        lo, hi = t["collision_interval_95"]
        block = (f"{RECORD_KEY}  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth\n"
                 f"  rollouts: {t['rollouts']}\n  seed: {t['seed']}\n"
                 f"  total_risk: {t['total_risk']:.4g}\n"
                 f"  standard_error: {t['standard_error']:.3g}\n"
                 f"  segment_risks: [{', '.join(f'{r:.4g}' for r in t['segment_risks'])}]\n"
                 f"  collision_probability: {t['collision_probability']:.4g}\n"
                 f"  collisions: {t['collisions']}\n"
                 f"  collision_interval_95: [{lo:.4g}, {hi:.4g}]\n")
        f.write_text(case_text(f).rstrip("\n") + "\n" + block, encoding="utf-8")


def finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def case_row(f: Path, sc, truth: dict, results: list, first_seed: int = 0) -> dict:
    """Per-case figures of the estimates against the truth (seeds from ``first_seed`` on)."""
    T, T_se, T_cp = truth["total_risk"], truth["standard_error"], truth["collision_probability"]
    T_up = T + Z95 * T_se
    valid = [r for r in results if r.valid]
    est = np.array([r.total_risk for r in valid])
    up = np.array([r.total_risk_upper for r in valid])
    cp = np.array([r.collision_probability for r in valid])
    row = {"case": f.stem, "system": sc.system, "segments": sc.segments,
           "obstacles": len(sc.obstacles), "threshold": sc.threshold,
           "description": sc.extra.get("description", ""),
           "truth": {k: truth[k] for k in ("rollouts", "total_risk", "standard_error",
                                           "collision_probability", "collisions",
                                           "collision_interval_95", "segment_risks")},
           "truth_upper": T_up, "seeds": len(results), "valid": len(valid),
           "invalid_reasons": sorted({r.reason for r in results if not r.valid}),
           "estimates": [{"seed": s, "valid": r.valid, "reason": r.reason,
                          "total_risk": finite(r.total_risk),
                          "total_risk_upper": finite(r.total_risk_upper),
                          "std_error": finite(r.std_error) if r.valid else None,
                          "collision_probability": finite(r.collision_probability) if r.valid else None,
                          "collision_probability_upper": finite(r.collision_probability_upper),
                          "segment_risks": [float(s_.risk) for s_ in r.segments] if r.valid else None,
                          "safe": r.safe, "model_margin": r.model_margin,
                          "samples_used": r.samples_used, "compute_time_s": r.compute_time_s}
                         for s, r in enumerate(results, start=first_seed)],
           "median_time_s": statistics.median(r.compute_time_s for r in results),
           "safe_count": sum(r.safe for r in results)}
    row["false_safe"] = row["safe_count"] if T_up > sc.threshold else 0
    row["covered"] = int(np.sum(up >= T)) if T > 0 else None
    if T > 0 and valid:
        ratio = est / T
        row.update(mean_ratio=float(est.mean() / T),
                   mean_ratio_se=float(ratio.std(ddof=1) / math.sqrt(ratio.size))
                   if ratio.size > 1 else None,
                   ratio_min=float(ratio.min()),
                   ratio_max=float(ratio.max()), ratios=ratio.tolist(),
                   upper_ratios=(up / T).tolist(), coverage=float(np.mean(up >= T)))
    if T_cp > 0 and valid and np.all(np.isfinite(cp)):
        row["touch_ratio"] = float(cp.mean() / T_cp)
    if T == 0:
        row["exact_zero"] = bool(np.all(est == 0)) if valid else None
    return row


def fmt_ratio(row: dict, key: str) -> str:
    """A ratio, with the standard error over the seeds where the row has one."""
    v = row.get(key)
    if v is None:
        return "n/a"
    se = row.get(key + "_se")
    return f"{v:.2f}" if se is None else f"{v:.2f} ± {se:.2f}"


def table(rows: list[dict]) -> list[str]:
    head = ("| case | sys | seg/obs | truth +- se (rollouts) | touch P [95 % CP] | mean est/truth ± se "
            "| min..max | upper >= truth | touch ratio | median time | zero | safe |")
    out = [head, "|" + "---|" * 12]
    for r in rows:
        t = r["truth"]
        lo, hi = t["collision_interval_95"]
        if t["total_risk"] > 0 and "mean_ratio" in r:
            rng = f"{r['ratio_min']:.2f}..{r['ratio_max']:.2f}"
            cov = f"{r['covered']}/{r['valid']}"
        else:
            rng, cov = "-", "-"
        zero = ("-" if t["total_risk"] > 0 else "n/a" if r.get("exact_zero") is None
                else "yes" if r["exact_zero"] else "NO")
        safe = f"{r['safe_count']}/{r['seeds']}"
        if r["false_safe"]:
            safe += " FALSE SAFE"
        if r["valid"] < r["seeds"]:
            safe += f" ({r['seeds'] - r['valid']} invalid)"
        out.append(
            f"| {r['case']} | {r['system'][:5]} | {r['segments']}/{r['obstacles']} | "
            f"{t['total_risk']:.2e} +- {t['standard_error']:.1e} ({t['rollouts']:.0e}) | "
            f"{t['collision_probability']:.1e} [{lo:.1e}, {hi:.1e}] | {fmt_ratio(r, 'mean_ratio')} | "
            f"{rng} | {cov} | {fmt_ratio(r, 'touch_ratio')} | {1000 * r['median_time_s']:.0f} ms | "
            f"{zero} | {safe} |")
    return out


def summary(rows: list[dict]) -> dict:
    rare = [r for r in rows if r["truth"]["total_risk"] > 0]
    zero = [r for r in rows if r["truth"]["total_risk"] == 0]
    lo, hi = RATIO_BAND
    in_band = [r["case"] for r in rare if "mean_ratio" in r and lo <= r["mean_ratio"] <= hi]
    touch = [r["case"] for r in rare if "touch_ratio" in r and lo <= r["touch_ratio"] <= hi]
    pairs = sum(r["valid"] for r in rare)
    covered = sum(r["covered"] or 0 for r in rare)
    return {"cases": len(rows), "rare_cases": len(rare), "zero_cases": len(zero),
            "ratio_in_band": len(in_band), "ratio_in_band_cases": in_band,
            "pairs": pairs, "pairs_covered": covered,
            "coverage": covered / pairs if pairs else math.nan,
            "touch_in_band": len(touch), "touch_cases_with_ratio": sum("touch_ratio" in r for r in rare),
            "exact_zeros": sum(bool(r.get("exact_zero")) for r in zero),
            "false_safe": sum(r["false_safe"] for r in rows),
            "false_safe_cases": [r["case"] for r in rows if r["false_safe"]],
            "invalid": sum(r["seeds"] - r["valid"] for r in rows),
            "estimates": sum(r["seeds"] for r in rows)}


def summary_lines(s: dict) -> list[str]:
    lo, hi = RATIO_BAND
    cov = "n/a" if not s["pairs"] else f"{100 * s['coverage']:.1f} %"
    where = f" in {', '.join(s['false_safe_cases'])}" if s["false_safe_cases"] else ""
    pairs = f"{s['pairs_covered']}/{s['pairs']}"
    return [
        f"- cases with mean estimate / truth in [{lo}, {hi}]: {s['ratio_in_band']}/{s['rare_cases']}",
        f"- (case, seed) pairs with total_risk_upper >= truth: {pairs} ({cov}; target >= "
        + f"{100 * COVERAGE_TARGET:.0f} %)",
        f"- cases with mean touch probability / truth in [{lo}, {hi}]: {s['touch_in_band']}/"
        + f"{s['rare_cases']}",
        f"- exact zeros where the truth is 0: {s['exact_zeros']}/{s['zero_cases']}",
        f"- false safe (safe while truth + 1.645 se > threshold): {s['false_safe']} (target 0)"
        + where,
        f"- invalid estimates: {s['invalid']}/{s['estimates']}"]


def plot(rows: list[dict], title: str, path: Path) -> None:
    rare = [r for r in rows if r["truth"]["total_risk"] > 0 and "ratios" in r]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(12, 8), sharex=True,
                                  gridspec_kw={"height_ratios": [2.2, 1]})
    floor = 0.02       # estimates of 0 are drawn on the floor of the log axis
    x = np.arange(len(rare))
    for i, r in enumerate(rare):
        ratios = np.maximum(np.asarray(r["ratios"]), floor)
        jitter = np.linspace(-0.15, 0.15, ratios.size) if ratios.size > 1 else np.zeros(1)
        ax.scatter(i - 0.08 + jitter, ratios, s=14, color="tab:blue", alpha=0.6,
                   label="estimate / truth (per seed)" if i == 0 else None)
        ax.scatter(i + 0.08 + jitter, np.maximum(r["upper_ratios"], floor), s=16, marker="v",
                   color="tab:red", alpha=0.6, label="upper bound / truth" if i == 0 else None)
        ax.plot([i - 0.3, i + 0.3], [max(r["mean_ratio"], floor)] * 2, color="k", lw=2,
                label="mean estimate / truth" if i == 0 else None)
        rel = r["truth"]["standard_error"] / r["truth"]["total_risk"]
        ax.errorbar(i + 0.3, 1.0, yerr=[[min(Z95 * rel, 1 - floor)], [Z95 * rel]], color="0.4",
                    capsize=2, lw=1, label="truth +- 1.645 se" if i == 0 else None)
    ax.axhspan(*RATIO_BAND, color="g", alpha=0.12, label=f"{RATIO_BAND[0]}..{RATIO_BAND[1]}")
    shown = [v for r in rare for v in r["ratios"] + r["upper_ratios"] if v > 0]
    ax.set_ylim(min([0.3] + [0.8 * v for v in shown]), max([5.0] + [1.25 * v for v in shown]))
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_yscale("log")
    ax.set_ylabel("ratio to ground truth")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    ax.grid(alpha=0.3, which="both", axis="y")
    ax2.bar(x, [r["coverage"] for r in rare], width=0.6, color="tab:red", alpha=0.7)
    ax2.axhline(COVERAGE_TARGET, color="k", ls="--", lw=1, label="95 %")
    ax2.set_ylim(0, 1.05)
    ax2.set_ylabel("seeds with upper >= truth")
    ax2.legend(fontsize=7, loc="lower left")
    ax2.set_xticks(x, [f"{r['case']}\n{r['truth']['total_risk']:.1e}" for r in rare],
                   rotation=40, ha="right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def margin_arg(text: str) -> float | str:
    return text if text == "auto" else float(text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="estimator seeds first..first+seeds-1 (tune on others than 0..9)")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--flow", default="network", choices=FLOWS)
    ap.add_argument("--estimator", default="importance", choices=sorted(ESTIMATORS))
    ap.add_argument("--model-margin", type=margin_arg, default="auto",
                    help="'auto' (the flow's calibrated margin) or metres")
    ap.add_argument("--suite", default="rare", choices=sorted(SUITES),
                    help="rare: benchmarks/cases; grid: benchmarks/cases/grid")
    ap.add_argument("--cases", default="*.yaml", help="glob of case files in the suite")
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--truth-cache", default=str(TRUTH_CACHE))
    ap.add_argument("--fresh-truth", action="store_true", help="recompute the ground truth")
    ap.add_argument("--truth-only", action="store_true", help="only compute (and cache) the truth")
    ap.add_argument("--record-truth", action="store_true",
                    help="write each case's truth into its ground_truth: record")
    args = ap.parse_args()
    cases = SUITES[args.suite]
    files = sorted(f for f in cases.glob("*.yaml") if fnmatch.fnmatch(f.name, args.cases))
    if not files:
        print(f"no case files match {args.cases!r} in {cases}", file=sys.stderr)
        return 1

    truth, timing = truths(files, Path(args.truth_cache), args.fresh_truth)
    total_wall = sum(truth[f.name]["wall_time_s"] for f in files)
    print(f"ground truth: {len(timing['computed'])} computed "
          f"({timing['computed_wall_time_s'] / 60:.1f} min), {len(timing['reused'])} from the "
          f"cache; {sum(truth[f.name]['rollouts'] for f in files):.3g} rollouts in all, "
          f"{total_wall / 60:.1f} min when computed")
    if args.record_truth:
        record_truth(files, truth)
        print(f"recorded the truth in {len(files)} case files")
    if args.truth_only:
        return 0

    flows: dict = {}
    rows = []
    for f in tqdm(files, desc="cases", unit="case"):
        sc = load_scenario(f)
        if sc.system not in flows:
            flows[sc.system] = make_flow(args.flow, sc.config)
            # warm-up: the first call pays for imports and allocation
            make_estimator(args.estimator, samples=100, seed=99,
                           model_margin=args.model_margin).estimate(sc, flows[sc.system])
        results = [make_estimator(args.estimator, samples=args.samples, seed=s,
                                  model_margin=args.model_margin).estimate(sc, flows[sc.system])
                   for s in tqdm(range(args.first_seed, args.first_seed + args.seeds),
                                 desc=f.stem, unit="seed", leave=False)]
        rows.append(case_row(f, sc, truth[f.name], results, args.first_seed))

    s = summary(rows)
    settings = {"estimator": args.estimator, "flow": args.flow, "samples": args.samples,
                "seeds": args.seeds, "first_seed": args.first_seed, "model_margin": args.model_margin,
                "truth": {"seed": TRUTH_SEED, "minimum": TRUTH_MINIMUM, "rel_se": TRUTH_REL_SE},
                "truth_wall_time_s": total_wall, "truth_computed_now": timing["computed"]}
    print(f"\n{args.estimator} on the {args.flow} flow, {args.samples} samples, {args.seeds} "
          f"seeds, model_margin {args.model_margin}\n")
    print("\n".join(table(rows)))
    print()
    print("\n".join(summary_lines(s)))
    reasons = sorted({x for r in rows for x in r["invalid_reasons"]})
    if reasons:
        print("invalid: " + "; ".join(reasons))

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = {"rare": "risk_coverage", "grid": "grid_coverage"}[args.suite]
    if (args.estimator, args.flow) != ("importance", "network"):
        stem += f"_{args.estimator}_{args.flow}"
    (out / f"{stem}.json").write_text(json.dumps(
        {"settings": settings, "summary": s, "cases": rows}, indent=1))
    plot(rows, f"{args.estimator} on the {args.flow} flow, {args.samples} samples, "
               f"{args.seeds} seeds: {s['pairs_covered']}/{s['pairs']} upper bounds >= truth, "
               f"{s['false_safe']} false safe", out / f"{stem}.png")
    print(f"wrote {out / (stem + '.json')} and {out / (stem + '.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
