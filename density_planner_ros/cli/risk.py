"""Risk of one scenario: ``risk`` (an estimator on the learned or exact flow),
``ground-truth`` (true-system Monte Carlo) and ``heatmap`` (the density's pictures).

``--scenario`` takes a file or a shipped name (``car_rare``: config/scenarios/car_rare.yaml)
and refuses a world file with the command that takes it. The flow, the estimators and the
scenario loader (torch, scipy) are imported inside each command once the flags and the file
are checked, so an error answers at once.
"""
from __future__ import annotations

import argparse
import statistics
from typing import Any

from density_planner_ros.cli.common import (MAX_ROLLOUTS, UsageError, add_json, add_quiet,
                                            check_out_dir, check_samples, emit, read_document,
                                            robot_arg, shipped_names)
from density_planner_ros.core.model.config import SYSTEMS, load_system_config
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES
from density_planner_ros.core.model.names import DEFAULT_ESTIMATOR, FLOWS
from density_planner_ros.core.model.names import ESTIMATOR_NAMES as ESTIMATORS


def _system_params(scenario: Any) -> dict[str, Any]:
    cfg = scenario.config
    return {"dt": cfg.dt, "gains": dict(cfg.gains),
            "initial_std": list(scenario.uncertainty.std),
            "disturbance_bounds": list(scenario.uncertainty.disturbance_bounds),
            "truncation_sigma": scenario.uncertainty.cut}


def _num(v: Any, fmt: str = ".3e") -> str:
    return "n/a" if v is None else format(v, fmt)


def risk_text(o: dict[str, Any]) -> str:
    """The human-readable form of a ``risk`` or ``ground-truth`` result."""
    conf = o.get("confidence", 0.95)
    head = (f"{o['estimator']} ({o['flow']} flow, {o['samples']} samples): Eq. 3 risk "
            f"{_num(o['total_risk'])} (upper {100 * conf:g}% bound "
            f"{_num(o.get('total_risk_upper'))}) -> {'SAFE' if o['safe'] else 'UNSAFE'} "
            f"(threshold {o['threshold']:g})")
    lines = [head]
    if not o["valid"]:
        lines.append(f"  invalid: {o['reason']}")
    else:
        lines.append(f"  P(touch an obstacle) {_num(o.get('collision_probability'))} (upper "
                     f"{_num(o.get('collision_probability_upper'))}); model margin "
                     f"{1e3 * o.get('model_margin', 0.0):.1f} mm; excluded tail mass "
                     f"{_num(o.get('excluded_mass'), '.1e')}")
        if o.get("closed_loop_samples"):
            lines.append(f"  {o['reason']}")
    lines += [f"  segment {s['index']}: risk {s['risk']:.3e} (upper {_num(s.get('risk_upper'))}) "
              f"{'safe' if s['safe'] else 'UNSAFE'}" for s in o["segments"]]
    lines.append(f"  compute time {o['compute_time_s']:.3f} s")
    return "\n".join(lines)


def _reference_used(scenario: Any) -> dict:
    """What a result was computed for beyond the scenario file's own keys: the reference
    controls and steps per segment (derived from ``path`` when the scenario has one), so
    a result can be checked against true-system Monte Carlo of that very reference."""
    out = {"reference_start": scenario.start.tolist(),
           "reference_controls": scenario.controls.tolist(),
           "steps_per_segment": scenario.steps_per_segment}
    if scenario.path is not None:
        out["path_reference"] = scenario.path.summary()
    if scenario.occupancy is not None:
        out["map"] = scenario.occupancy.summary() | {
            "footprint_radius": scenario.footprint_radius}
    return out


def margin_arg(text: str) -> float | str:
    """``auto`` or a number of metres (the estimator validates its range)."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise UsageError(f"--model-margin must be 'auto' or metres, got {text!r}") from None


def _scenario(args: argparse.Namespace, horizon: int | None = None) -> Any:
    """The ``--scenario`` file or name, read once and validated, for ``--robot`` if given
    (another robot of the same kinematics) or the robot it names."""
    robot = robot_arg(args.robot) if getattr(args, "robot", None) else None
    path, data = read_document(args.scenario, "scenario", "--scenario")
    # numpy and the world's geometry: loaded once the flags and the file are known good
    from density_planner_ros.core.world.scenario import scenario_from_dict
    return scenario_from_dict(data, horizon, path.parent,
                              load_system_config(robot) if robot else None)


def cmd_risk(args: argparse.Namespace) -> int:
    check_samples(args.samples)
    if args.repeat < 1:
        raise UsageError("--repeat must be >= 1")
    margin = margin_arg(args.model_margin)
    scenario = _scenario(args)
    # torch (the flow network) and scipy (the bounds): after every input is checked
    from density_planner_ros.core.density.flow import make_flow
    # local: torch (argument errors answer before it loads)
    from density_planner_ros.core.risk import make_estimator
    flow = make_flow(args.flow, scenario.config, args.checkpoint)
    if scenario.steps_per_segment > flow.horizon:
        raise UsageError(f"steps_per_segment {scenario.steps_per_segment} exceeds the network "
                         f"horizon of {flow.horizon} steps")
    try:
        estimator = make_estimator(args.estimator, samples=args.samples, seed=args.seed,
                                   model_margin=margin, confidence=args.confidence,
                                   resimulate=args.resimulate)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    results = [estimator.estimate(scenario, flow) for _ in range(args.repeat)]
    out = results[-1].to_dict()
    times = [r.compute_time_s for r in results]
    out.update({"compute_time_s": statistics.median(times), "compute_times_s": times,
                "repeat": args.repeat, "seed": args.seed, "system": scenario.system,
                "system_params": _system_params(scenario), **_reference_used(scenario)})
    emit(out, args.json, risk_text)
    return 0 if results[-1].valid else 3


def cmd_ground_truth(args: argparse.Namespace) -> int:
    if not 1 <= args.rollouts <= MAX_ROLLOUTS:
        raise UsageError(f"-n must be in 1..{MAX_ROLLOUTS:_} (10^8 rollouts take hours)")
    scenario = _scenario(args, horizon=10**6)
    from density_planner_ros.core.risk.ground_truth import ground_truth   # torch (core.risk)
    gt = ground_truth(scenario, args.rollouts, args.seed, progress=not args.quiet)
    out = gt.to_dict()
    out.update({"seed": args.seed, "system": scenario.system,
                "system_params": _system_params(scenario), **_reference_used(scenario)})
    emit(out, args.json, risk_text)
    return 0


def cmd_heatmap(args: argparse.Namespace) -> int:
    check_samples(args.samples)
    check_out_dir(args.out)
    scenario = _scenario(args)
    # torch (the flow), matplotlib (the pictures)
    from density_planner_ros.analysis.heatmap import render
    # local: torch (argument errors answer before it loads)
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.risk import EstimateInvalid
    flow = make_flow(args.flow, scenario.config, args.checkpoint)
    try:
        paths = render(scenario, flow, args.out, samples=args.samples, seed=args.seed)
    except EstimateInvalid as exc:
        raise UsageError(f"cannot draw the density: {exc}") from exc
    for p in paths:
        print(f"wrote {p}")
    return 0


# ----------------------------------------------------------------- parsers
FLOW_HELP = ("network: the all-steps net; paper-network: the paper's (e0, d, u, t) net; "
             "exact: the true closed loop")


def add_scenario(p: argparse.ArgumentParser) -> None:
    names = ", ".join(shipped_names("scenario"))
    p.add_argument("--scenario", required=True, metavar="FILE|NAME",
                   help=f"a risk scenario YAML file or a shipped name ({names})")


def add_robot(p: argparse.ArgumentParser, dest: str = "robot", default: str | None = None,
              what: str = "check the scenario for this robot instead of the one it names "
                          "(same kinematics)") -> None:
    """``--robot NAME|FILE``, ``--system`` its older spelling for the shipped names."""
    p.add_argument("--robot", "--system", dest=dest, default=default, metavar="NAME|FILE",
                   help=f"robot: a name of config/robots/ ({', '.join(SYSTEMS)}) or a robot "
                        f"file (docs/robots.md); {what}"
                        + ("" if default else " (default: the scenario's own)"))


def _flow(p: argparse.ArgumentParser) -> None:
    p.add_argument("--flow", choices=FLOWS, default="network", help=FLOW_HELP)
    p.add_argument("--checkpoint", default=None,
                   help="a .pt file for the network flows (default: the shipped one)")


def add_parsers(sub: Any) -> None:
    r = sub.add_parser("risk", help="collision risk of a scenario's reference plan")
    add_scenario(r)
    add_robot(r)
    r.add_argument("--estimator", choices=ESTIMATORS, default=DEFAULT_ESTIMATOR,
                   help="risk estimator")
    r.add_argument("--samples", type=int, default=DEFAULT_SAMPLES,
                   help="initial-state samples of the estimator")
    r.add_argument("--seed", type=int, default=0, help="seed of the estimator's draws")
    r.add_argument("--repeat", type=int, default=1, help="runs; compute_time_s is their median")
    _flow(r)
    r.add_argument("--model-margin", default="auto",
                   help="obstacle inflation for the flow model's error: auto (the checkpoint's "
                        "calibrated per-step bound; 0 for the exact flow) or metres")
    r.add_argument("--confidence", type=float, default=0.95,
                   help="confidence of the one-sided upper bounds")
    r.add_argument("--no-resimulate", dest="resimulate", action="store_false",
                   help="point estimates from the flow model alone (default: the samples "
                        "inside an inflated obstacle are re-simulated on the true closed loop)")
    add_json(r)
    r.set_defaults(func=cmd_risk)

    gt = sub.add_parser("ground-truth", help="true-system Monte Carlo of a scenario")
    add_scenario(gt)
    add_robot(gt)
    gt.add_argument("-n", "--rollouts", type=int, default=1_000_000,
                    help=f"rollouts of the true closed loop (1..{MAX_ROLLOUTS:_})")
    gt.add_argument("--seed", type=int, default=0, help="seed of the rollouts")
    add_json(gt)
    add_quiet(gt)
    gt.set_defaults(func=cmd_ground_truth)

    h = sub.add_parser("heatmap", help="PNGs of the estimated density (paper Fig. 3)")
    add_scenario(h)
    h.add_argument("--out", required=True, help="directory for the PNGs")
    h.add_argument("--samples", type=int, default=2000, help="initial-state samples")
    h.add_argument("--seed", type=int, default=0, help="seed of the samples")
    _flow(h)
    h.set_defaults(func=cmd_heatmap)
