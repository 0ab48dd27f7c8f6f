"""The paper robots' estimates of the shipped scenarios, as exact JSON: the reference the
robot-file path is compared to bitwise (test/test_robots.py).

Every scenario of config/scenarios/ is checked by the importance and Monte Carlo
estimators through the shipped network and by the importance estimator through the exact
closed loop (fixed seeds), and run for a few thousand true-system Monte Carlo rollouts;
the errors of the exact error flow and a reference rollout of each robot are hashed. JSON
writes floats by ``repr``, which reads back to the same bits.

    python tools/paper_robot_estimates.py --out test/reference/paper_robot_estimates.json
    python tools/paper_robot_estimates.py --check test/reference/paper_robot_estimates.json
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: (estimator, flow, samples, seed) of the checks recorded per scenario
CHECKS = (("importance", "network", 1000, 0), ("monte_carlo", "network", 2000, 1),
          ("importance", "exact", 1000, 2))
#: true-system rollouts per scenario (and their seed)
ROLLOUTS, GT_SEED = 4000, 3


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _result(d: dict[str, Any]) -> dict[str, Any]:
    """A result's dict without its timings."""
    d = {k: v for k, v in d.items() if "time" not in k}
    d["segments"] = [{k: v for k, v in s.items() if "time" not in k} for s in d["segments"]]
    return d


def _plain(value: Any) -> Any:
    """numpy scalars as Python ones (the same bits)."""
    return value.item()


def record() -> dict[str, Any]:
    """Every recorded figure, keyed by scenario file name and robot name."""
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.model.systems import TrackingSystem
    from density_planner_ros.core.risk import make_estimator
    from density_planner_ros.core.risk.ground_truth import ground_truth
    from density_planner_ros.core.world.scenario import load_scenario
    out: dict[str, Any] = {"scenarios": {}, "dynamics": {}}
    flows: dict[tuple[str, str], Any] = {}
    for file in sorted((ROOT / "config" / "scenarios").glob("*.yaml")):
        sc = load_scenario(file)
        entry = {}
        for est, flow_name, samples, seed in CHECKS:
            key = (sc.system, flow_name)
            if key not in flows:
                flows[key] = make_flow(flow_name, sc.config)
            r = make_estimator(est, samples=samples, seed=seed).estimate(sc, flows[key])
            entry[f"{est}/{flow_name}"] = _result(r.to_dict())
        gt = ground_truth(load_scenario(file, horizon=10**6), ROLLOUTS, GT_SEED, progress=False)
        entry["ground_truth"] = _result(gt.to_dict())
        out["scenarios"][file.name] = entry
    for name in sorted({sc_sys for sc_sys, _ in flows}):
        config = flows[(name, "network")].config
        system = TrackingSystem(config)
        rng = np.random.default_rng(4)
        e0 = rng.uniform(-0.3, 0.3, size=(64, config.error_dim))
        d = rng.uniform(-0.05, 0.05, size=(64, config.disturbance_dim))
        u = np.array(config.control_high) * 0.5
        es, lr = system.error_flow(e0, d, u, 50)
        ref = system.reference_rollout(np.zeros(config.state_dim), np.array([u, u * 0.8]), 50)
        out["dynamics"][name] = {"error_flow": _digest(es, lr), "reference": _digest(ref)}
    return out


def differences(got: dict[str, Any], want: dict[str, Any]) -> list[str]:
    """Where ``got`` differs from the recorded ``want``: every recorded value must be the
    same; a key added since (a count the recording predates) must be 0 or empty. A
    scenario added since is not compared (it has no recording)."""
    out = []
    if got["dynamics"] != want["dynamics"]:
        out.append("dynamics")
    out += [f"{name} missing" for name in sorted(set(want["scenarios"]) - set(got["scenarios"]))]
    for name, checks in want["scenarios"].items():
        for check, recorded in checks.items():
            result = got["scenarios"].get(name, {}).get(check, {})
            if any(result.get(k, object()) != v for k, v in recorded.items()) or any(
                    result[k] for k in set(result) - set(recorded)):
                out.append(f"{name} {check}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--out", help="write the figures to this JSON file")
    g.add_argument("--check", help="compare the figures to this JSON file")
    args = p.parse_args(argv)
    figures = json.loads(json.dumps(record(), default=_plain))
    if args.out:
        Path(args.out).write_text(json.dumps(figures, indent=1, sort_keys=True) + "\n")
        print(f"wrote {args.out}")
        return 0
    diff = differences(figures, json.loads(Path(args.check).read_text()))
    if diff:
        print(f"differs from the recorded figures: {', '.join(diff)}", file=sys.stderr)
        return 1
    print("bitwise the same as the recorded figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
