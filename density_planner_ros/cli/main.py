"""``density-planner``: the command line of the numerical core.

Subcommands print human-readable text by default and one JSON object with ``--json``.
Errors in user input exit with status 2 and a one-line reason on stderr.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

from density_planner_ros.core.model.config import SYSTEMS, ConfigError, load_system_config
from density_planner_ros.core.model.defaults import DEFAULT_SAMPLES, MAX_SAMPLES, MIN_SAMPLES
from density_planner_ros.core.model.names import ARCHITECTURES as ARCHES
from density_planner_ros.core.model.names import DEFAULT_ESTIMATOR, FLOWS
from density_planner_ros.core.model.names import ESTIMATOR_NAMES as ESTIMATORS

DATA_DIR = Path("data")
#: Largest true-system Monte Carlo run (ground-truth -n, evaluate --rollouts)
MAX_ROLLOUTS = 100_000_000


class UsageError(Exception):
    """Bad user input: reported as one line, exit status 2."""


def _check_samples(n: int, flag: str = "--samples") -> None:
    if not MIN_SAMPLES <= n <= MAX_SAMPLES:
        raise UsageError(f"{flag} must be in {MIN_SAMPLES}..{MAX_SAMPLES:_}, got {n}")


def _check_out_dir(path: str | Path, flag: str = "--out") -> Path:
    """An output directory that can be made and written, checked before any work is done:
    not an existing file, not under a file, in a writable directory."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {path} is a file, not a directory")
    parent = p
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{flag} {path}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: {parent} is not writable")
    return p


def _emit(obj: dict[str, Any], as_json: bool, text: Callable[[dict[str, Any]], str]) -> None:
    print(json.dumps(obj) if as_json else text(obj))


# ----------------------------------------------------------------- learned density
def cmd_generate_data(args: argparse.Namespace) -> int:
    from density_planner_ros.core.density import dataset
    cfg = load_system_config(args.system)
    n = args.trajectories or cfg.training.trajectories
    out = Path(args.out) if args.out else DATA_DIR / f"{args.system}_seed{args.seed}.npz"
    data = dataset.generate(cfg, n, args.seed, progress=not args.quiet)
    data.save(out)
    print(f"wrote {n} {args.system} trajectories x {cfg.horizon} steps (seed {args.seed}) to {out}")
    return 0


def _load_or_generate(system: str, path: str | None, seed: int, n: int | None, quiet: bool):
    from density_planner_ros.core.density import dataset
    cfg = load_system_config(system)
    if path:
        data = dataset.TrajectoryData.load(path)
        if data.system != cfg.system:
            raise UsageError(f"{path} holds {data.system} data, not {cfg.system}")
        return cfg, data
    return cfg, dataset.generate(cfg, n or cfg.training.trajectories, seed, progress=not quiet)


def cmd_train(args: argparse.Namespace) -> int:
    from density_planner_ros.core.density import network, training
    from density_planner_ros.resources import share_path
    if (args.system is None) == (args.robot is None):
        raise UsageError("give one of --system and --robot")
    robot = args.robot or args.system
    cfg, data = _load_or_generate(robot, args.data, args.data_seed, None, args.quiet)
    n_val = cfg.training.validation if len(data) == cfg.training.trajectories else max(1, len(data) // 5)
    train_data, val_data = data.subset(slice(0, len(data) - n_val)), data.subset(slice(len(data) - n_val, None))
    settings = training.TrainSettings(epochs=args.epochs, seed=args.seed, threads=args.threads,
                                      arch=args.arch, batch_size=args.batch_size,
                                      max_lr=args.max_lr, hidden=args.hidden,
                                      layers=args.layers, skip=args.skip)
    net, metrics = training.train(cfg, train_data, val_data, settings, progress=not args.quiet)
    from density_planner_ros.core.density.flow import checkpoint_file
    if args.out:
        out = Path(args.out)
    elif args.robot:              # a robot file's network goes beside it
        out = Path(args.robot).parent / checkpoint_file(cfg.system, args.arch) \
            if cfg.base_dir is not None else share_path("models", checkpoint_file(cfg.system, args.arch))
    else:
        out = share_path("models").joinpath(checkpoint_file(args.system, args.arch))
    import torch
    meta = {"data_seed": data.seed, "train_seed": settings.seed, "epochs": settings.epochs,
            "batch_size": settings.batch_size, "max_lr": settings.max_lr,
            "architecture": f"MLP {settings.layers}x{settings.hidden} ReLU, " + (
                "input (e0, d, u_ref, t)" if args.arch == "time"
                else f"input (e0, d, u_ref), all {cfg.horizon} steps out")
                + (", bilinear skip" if args.skip == "bilinear" else ""),
            "torch": str(torch.__version__), "validation": metrics}
    from density_planner_ros.core.density.calibration import calibrate
    from density_planner_ros.core.density.flow import NetworkFlow
    model = network.LoadedModel(net, cfg.system, cfg.to_dict(), meta, None, "")
    meta["calibration"] = calibrate(NetworkFlow(model, cfg), cfg, seed=args.data_seed)
    network.save_checkpoint(out, net, cfg, meta)
    _update_manifest(out)
    network.load_checkpoint(out, cfg)  # what we ship must pass the loader that guards it
    if args.robot and cfg.base_dir is not None and out.resolve().parent == Path(cfg.base_dir):
        _name_network(Path(args.robot), args.arch, out.name, settings)
    print(json.dumps({"checkpoint": str(out), **metrics,
                      "calibration_max_bound_m": meta["calibration"]["max_bound"]}, indent=2))
    return 0


def _name_network(robot: Path, arch: str, checkpoint: str, settings: Any) -> None:
    """Record a network trained beside a robot file in its ``network`` section (the file's
    leading comment lines kept), so the robot's checks find it."""
    import yaml

    from density_planner_ros.core.model.config import SystemConfig, read_yaml_file
    import itertools
    lines = robot.read_text(encoding="utf-8").splitlines(keepends=True)
    header = "".join(itertools.takewhile(lambda line: line.startswith("#"), lines))
    data = read_yaml_file(robot, "robot")
    data.setdefault("network", {})[arch] = {"checkpoint": checkpoint, "hidden": settings.hidden,
                                            "layers": settings.layers, "skip": settings.skip}
    SystemConfig.from_dict(data, robot.resolve().parent)   # still a valid robot file
    robot.write_text(header + yaml.safe_dump(data, sort_keys=False), encoding="utf-8")


def _update_manifest(path: Path) -> None:
    """A checkpoint written into the shipped models/ directory is recorded in its manifest."""
    from density_planner_ros.core.density import network
    try:
        shipped = network.shipped_models_dir().resolve()
    except FileNotFoundError:
        return
    if path.resolve().parent == shipped:
        network.write_manifest(shipped)


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Measure a checkpoint's position error against the exact closed loop on the operating
    distribution and store the per-step bound in its metadata (core.density.calibration)."""
    from density_planner_ros.core.density import network
    from density_planner_ros.core.density.calibration import calibrate
    from density_planner_ros.core.density.flow import NetworkFlow
    if (args.system is None) == (args.robot is None):
        raise UsageError("give one of --system and --robot")
    cfg = load_system_config(args.robot or args.system)
    if args.checkpoint:
        path = Path(args.checkpoint)
    else:
        path = cfg.checkpoint_path(args.arch) or default_checkpoint(cfg.system, args.arch)
    if args.draws < 100 or not 0.5 <= args.coverage < 1:
        raise UsageError("--draws must be >= 100 and --coverage in [0.5, 1)")
    model = network.load_checkpoint(path, cfg)
    record = calibrate(NetworkFlow(model, cfg), cfg, draws=args.draws, coverage=args.coverage,
                       segments=args.segments, seed=args.seed)
    out = Path(args.out) if args.out else path
    if not args.dry_run:
        meta = dict(model.metadata)
        meta["calibration"] = record
        # the checkpoint's own config (its training box) is kept, never today's YAML
        network.save_checkpoint(out, model.net, model.config, meta)
        _update_manifest(out)
        network.load_checkpoint(out, cfg)
    record = {"checkpoint": str(out), "written": not args.dry_run, **record}

    def text(o: dict[str, Any]) -> str:
        def row(q: list[float]) -> str:
            return (f"step 1 {1e3 * q[0]:.2f} mm, step {len(q) // 2} "
                    f"{1e3 * q[len(q) // 2 - 1]:.2f} mm, step {len(q)} {1e3 * q[-1]:.2f} mm")
        return (f"{cfg.system} ({model.net.arch} network): position error bound at "
                f"{100 * o['coverage']:g}% coverage from {o['draws']} held-out draws x "
                f"{o['segments']} chained segments\n  first segment: "
                f"{row(o['first_segment'])}\n  chained segments: {row(o['chained_segments'])}"
                f"\n  largest {1e3 * o['max_bound']:.2f} mm (median score "
                f"{1e3 * o['median_score']:.2f} mm)"
                + ("" if not o["written"] else f"; written to {o['checkpoint']}"))

    _emit(record, args.json, text)
    return 0


def default_checkpoint(system: str, arch: str = "time") -> Path:
    from density_planner_ros.core.density.flow import checkpoint_file
    from density_planner_ros.resources import share_path
    return share_path("models", checkpoint_file(system, arch))


def cmd_model_info(args: argparse.Namespace) -> int:
    from density_planner_ros.core.density.network import load_checkpoint
    systems = [args.system] if args.system else list(SYSTEMS)
    out: dict[str, Any] = {}
    jobs = ([(s, "given") for s in systems] if args.checkpoint
            else [(s, a) for s in systems for a in ARCHES])
    for system, arch in jobs:
        path = Path(args.checkpoint) if args.checkpoint else default_checkpoint(system, arch)
        model = load_checkpoint(path, load_system_config(system))
        cal = model.metadata.get("calibration") or {}
        valid_cal = bool(cal) and cal.get("fingerprint") == model.fingerprint
        out[f"{system}/{model.net.arch}"] = {"path": str(path), "sha256": model.sha256,
                       "provenance": model.provenance,
                       "calibration_valid": valid_cal,
                       "calibration_max_bound_m": cal.get("max_bound") if valid_cal else None,
                       "system": model.system, "arch": model.net.arch,
                       "dims": {"error": model.net.error_dim,
                                "disturbance": model.net.disturbance_dim,
                                "control": model.net.control_dim},
                       "config": model.config, "metadata": model.metadata}

    def text(o: dict[str, Any]) -> str:
        lines = []
        for s, m in o.items():
            v = m["metadata"].get("validation", {})
            lines.append(f"{s}: {m['path']} (sha256 {m['sha256'][:12]}, {m['provenance']})")
            bound = m["calibration_max_bound_m"]
            lines.append("  calibrated position-error bound: " + (
                f"{1e3 * bound:.2f} mm" if bound is not None else
                "none valid for this model (run density-planner calibrate)"))
            lines.append(f"  architecture: {m['metadata'].get('architecture')}")
            lines.append(f"  data seed {m['metadata'].get('data_seed')}, epochs "
                         f"{m['metadata'].get('epochs')}, train time "
                         f"{v.get('train_time_s', float('nan')):.0f} s")
            pct = v.get("state_rmse_percent_of_range", {})
            lines.append("  validation state RMSE (% of range): "
                         + ", ".join(f"{k} {x:.3f}" for k, x in pct.items()))
            lines.append(f"  validation log-density-ratio RMSE: {v.get('log_ratio_rmse', float('nan')):.4f}")
        return "\n".join(lines)

    _emit(out, args.json, text)
    return 0


def cmd_model_eval(args: argparse.Namespace) -> int:
    from density_planner_ros.core.density import dataset, training
    from density_planner_ros.core.density.network import load_checkpoint
    cfg = load_system_config(args.system)
    path = Path(args.checkpoint) if args.checkpoint else default_checkpoint(args.system, args.arch)
    model = load_checkpoint(path, cfg)
    if args.seed == model.metadata.get("data_seed"):
        raise UsageError(f"seed {args.seed} is the training data seed; pick another for a held-out set")
    data = dataset.generate(cfg, args.trajectories, args.seed, progress=not args.quiet)
    metrics = training.evaluate(model.net, data, cfg)
    metrics.update({"system": args.system, "arch": model.net.arch, "seed": args.seed,
                    "checkpoint": str(path)})

    def text(o: dict[str, Any]) -> str:
        pct = ", ".join(f"{k} {v:.3f}%" for k, v in o["state_rmse_percent_of_range"].items())
        return (f"{o['system']} ({o['arch']} network): held-out seed {o['seed']}, "
                f"{o['trajectories']} trajectories\n"
                f"  state RMSE (% of range): {pct}\n"
                f"  log-density-ratio RMSE: {o['log_ratio_rmse']:.4f}")

    _emit(metrics, args.json, text)
    return 0


# ----------------------------------------------------------------- robots from recordings
def _robot(arg: str) -> tuple[Any, Any]:
    """(config, closed loop) of ``--robot``: a robot's name or a robot file (one written by
    ``identify`` included)."""
    from density_planner_ros.core.model.config import load_robot
    from density_planner_ros.core.model.systems import TrackingSystem
    cfg = load_robot(arg)
    return cfg, TrackingSystem(cfg)


def cmd_record_runs(args: argparse.Namespace) -> int:
    """Simulate a robot along random seeded references and write one MCAP per run."""
    from density_planner_ros.analysis.recorded_runs import RunSettings, record_runs
    if args.runs < 1:
        raise UsageError("--runs must be >= 1")
    _check_out_dir(args.out)
    cfg, system = _robot(args.robot)
    if cfg.kinematics != "unicycle":
        raise UsageError(f"record-runs drives unicycle robots (a nav_msgs/Path is planar), "
                         f"not {cfg.kinematics} kinematics")
    try:
        settings = RunSettings(duration_s=args.duration, equal_stamps=args.equal_stamps)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    files = record_runs(system, args.runs, args.out, args.seed, settings,
                        progress=not args.quiet)
    _emit({"files": [str(f) for f in files], "robot": args.robot, "seed": args.seed,
           "duration_s": args.duration}, args.json,
          lambda o: f"wrote {len(o['files'])} runs of {args.duration:g} s to {args.out}")
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    """Fit a robot's closed loop from its recorded runs; write a robot file (identified)."""
    from density_planner_ros.analysis.identification import fitting, recordings, report
    from density_planner_ros.core.world.path_reference import SpeedProfile
    base, _ = _robot(args.base)
    try:
        settings = fitting.FitSettings(epochs=args.epochs, hidden=args.hidden,
                                       layers=args.layers, held_out=args.held_out,
                                       seed=args.seed, threads=args.threads)
        profile = SpeedProfile(nominal_speed=args.nominal_speed)
    except ConfigError as exc:
        raise UsageError(str(exc)) from exc
    if args.min_runs < 2:
        raise UsageError("--min-runs must be >= 2 (one run to fit, one held out)")
    topics = recordings.Topics(odom=args.odom_topic, plan=args.plan_topic,
                               cmd_vel=args.cmd_vel_topic, tf=args.tf_topic,
                               tf_static=args.tf_static_topic)
    out = report.identify(args.bags, args.out, base=base, topics=topics, profile=profile,
                          min_runs=args.min_runs, settings=settings,
                          progress=not (args.quiet or args.json))
    _emit(out, args.json, lambda o: report.table(o) + "\nwrote " + ", ".join(
        o["files"].values()))
    return 0


# ----------------------------------------------------------------- risk
def _system_params(scenario) -> dict[str, Any]:
    cfg = scenario.config
    return {"dt": cfg.dt, "gains": dict(cfg.gains),
            "initial_std": list(scenario.uncertainty.std),
            "disturbance_bounds": list(scenario.uncertainty.disturbance_bounds),
            "truncation_sigma": scenario.uncertainty.cut}


def _num(v: Any, fmt: str = ".3e") -> str:
    return "n/a" if v is None else format(v, fmt)


def _risk_text(o: dict[str, Any]) -> str:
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


def cmd_risk(args: argparse.Namespace) -> int:
    import statistics

    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.risk import make_estimator
    from density_planner_ros.core.world.scenario import load_scenario
    _check_samples(args.samples)
    if args.repeat < 1:
        raise UsageError("--repeat must be >= 1")
    scenario = load_scenario(args.scenario, robot=_robot(args))
    flow = make_flow(args.flow, scenario.config, args.checkpoint)
    if scenario.steps_per_segment > flow.horizon:
        raise UsageError(f"steps_per_segment {scenario.steps_per_segment} exceeds the network "
                         f"horizon of {flow.horizon} steps")
    try:
        estimator = make_estimator(args.estimator, samples=args.samples, seed=args.seed,
                                   model_margin=_margin_arg(args.model_margin),
                                   confidence=args.confidence, resimulate=args.resimulate)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    results = [estimator.estimate(scenario, flow) for _ in range(args.repeat)]
    out = results[-1].to_dict()
    times = [r.compute_time_s for r in results]
    out.update({"compute_time_s": statistics.median(times), "compute_times_s": times,
                "repeat": args.repeat, "seed": args.seed, "system": scenario.system,
                "system_params": _system_params(scenario), **_reference_used(scenario)})
    _emit(out, args.json, _risk_text)
    return 0 if results[-1].valid else 3


def _reference_used(scenario) -> dict:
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


def _robot(args: argparse.Namespace):
    """The ``--robot`` a scenario is checked for (None: the robot it names)."""
    return load_system_config(args.robot) if args.robot else None


def _add_robot(p: argparse.ArgumentParser, dest: str = "robot", default: str | None = None,
               what: str = "check the scenario for this robot instead of the one it names "
                           "(same kinematics)") -> None:
    """``--robot NAME|FILE``, ``--system`` its older spelling for the shipped names."""
    p.add_argument("--robot", "--system", dest=dest, default=default, metavar="NAME|FILE",
                   help=f"robot: a name of config/robots/ ({', '.join(SYSTEMS)}) or a robot "
                        f"file (docs/robots.md); {what}")


def _margin_arg(text: str) -> float | str:
    """``auto`` or a number of metres (the estimator validates its range)."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise UsageError(f"--model-margin must be 'auto' or metres, got {text!r}") from None


def cmd_ground_truth(args: argparse.Namespace) -> int:
    from density_planner_ros.core.risk.ground_truth import ground_truth
    from density_planner_ros.core.world.scenario import load_scenario
    if not 1 <= args.rollouts <= MAX_ROLLOUTS:
        raise UsageError(f"-n must be in 1..{MAX_ROLLOUTS:_} (10^8 rollouts take hours)")
    scenario = load_scenario(args.scenario, horizon=10**6, robot=_robot(args))
    gt = ground_truth(scenario, args.rollouts, args.seed, progress=not args.quiet)
    out = gt.to_dict()
    out.update({"seed": args.seed, "system": scenario.system,
                "system_params": _system_params(scenario), **_reference_used(scenario)})
    _emit(out, args.json, _risk_text)
    return 0


def cmd_heatmap(args: argparse.Namespace) -> int:
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.analysis.heatmap import render
    from density_planner_ros.core.risk import EstimateInvalid
    from density_planner_ros.core.world.scenario import load_scenario
    _check_samples(args.samples)
    _check_out_dir(args.out)
    scenario = load_scenario(args.scenario)
    flow = make_flow(args.flow, scenario.config, args.checkpoint)
    try:
        paths = render(scenario, flow, args.out, samples=args.samples, seed=args.seed)
    except EstimateInvalid as exc:
        raise UsageError(f"cannot draw the density: {exc}") from exc
    for p in paths:
        print(f"wrote {p}")
    return 0


# ----------------------------------------------------------------- ROS demo
def cmd_demo(args: argparse.Namespace) -> int:
    """The closed loop: all four nodes as processes over DDS (density_planner_ros.demo.closed_loop)."""
    import yaml

    from density_planner_ros.graph.processes import NODES as NODE_NAMES
    from density_planner_ros.demo.closed_loop import run_demo
    if args.timeout <= 0:
        raise UsageError("--timeout must be > 0")
    if args.map:
        from density_planner_ros.demo.office import run_office_demo
        code, _ = run_office_demo(timeout=args.timeout, domain_id=args.domain_id,
                                  log_dir=args.log_dir, png=args.png, as_json=args.json)
        return code
    extra: dict[str, dict[str, object]] = {}
    for item in args.param or []:
        node, sep, rest = item.partition(":")
        name, eq, value = rest.partition("=")
        if not (sep and eq and node and name):
            raise UsageError(f"--param {item!r}: expected NODE:NAME=VALUE")
        if node not in NODE_NAMES:
            raise UsageError(f"--param {item!r}: unknown node {node!r}; one of {NODE_NAMES}")
        extra.setdefault(node, {})[name] = yaml.safe_load(value)
    code, _ = run_demo(system=args.system, scenario=args.scenario, timeout=args.timeout,
                       domain_id=args.domain_id, png=args.png, estimator=args.estimator,
                       seed=args.seed, execute_segments=args.execute_segments,
                       rate=args.rate, log_dir=args.log_dir, as_json=args.json, extra=extra,
                       namespace=args.namespace, use_sim_time=args.use_sim_time == "true",
                       bag=None if args.bag in ("", "none") else
                       (args.bag or f"bags/{Path(args.system).stem}_last_run.mcap"))
    return code


# ----------------------------------------------------------------- planning evaluation
def cmd_evaluate(args: argparse.Namespace) -> int:
    """The paper's Fig. 8: every method on seeded random environments (analysis.evaluation)."""
    from density_planner_ros.analysis.evaluation import evaluate, write_outputs
    if args.envs is not None and args.envs < 1:
        raise UsageError("--envs must be >= 1")
    if args.rollouts is not None and not 1 <= args.rollouts <= MAX_ROLLOUTS:
        raise UsageError(f"--rollouts must be in 1..{MAX_ROLLOUTS:_}")
    if args.samples is not None:
        _check_samples(args.samples)
    _check_out_dir(args.out)          # before the evaluation (minutes), not after it
    if args.report:                   # render a saved run again: no planning, no rollouts
        from density_planner_ros.core.model.config import ConfigError
        from density_planner_ros.analysis.evaluation import EvaluationReport
        try:                          # JSON, not YAML: YAML 1.1 reads 1e-05 as a string
            data = json.loads(Path(args.report).read_text(encoding="utf-8"))
            report = EvaluationReport.from_dict(data, args.config)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise UsageError(f"{args.report}: not readable as JSON: {exc}") from exc
        except ConfigError as exc:
            raise UsageError(f"{args.report}: {exc}") from exc
        if report.system != args.system:
            raise UsageError(f"{args.report} is a {report.system} evaluation, not {args.system}")
    else:
        if args.jobs < 1:
            raise UsageError("--jobs must be >= 1")
        report = evaluate(args.system, seed=args.seed, config_path=args.config,
                          family=args.family, progress=not args.quiet, jobs=args.jobs,
                          scheduler=args.scheduler,
                          envs=args.envs,
                          rollouts=args.rollouts,
                          methods=tuple(args.methods) if args.methods else None,
                          estimator=args.estimator, samples=args.samples, flow=args.flow)
    files = write_outputs(report, args.out)
    out = report.to_dict(details=False)
    out["files"] = files
    if out["envs"] < out["requested_envs"]:
        print(f"density-planner evaluate: warning: only {out['envs']} of "
              f"{out['requested_envs']} environments had a feasible original plan in "
              f"{out['attempts']} draws", file=sys.stderr)
    _emit(out, args.json, lambda o: "\n".join(
        [report.table(), "", f"wall time {o['wall_time_s']:.0f} s; wrote "
         + ", ".join(o["files"].values())]))
    return 0


# ----------------------------------------------------------------- MCAP bags
def cmd_bag_repair(args: argparse.Namespace) -> int:
    """Rewrite a cut-short .mcap (recorder killed) into a complete file (bag.repair)."""
    from density_planner_ros.bag.reader import BagError
    from density_planner_ros.bag.repair import repair
    try:
        report = repair(args.input, args.output, compression=args.compression)
    except (BagError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    except FileNotFoundError:
        raise
    except OSError as exc:            # unreadable input, output under a file, disk full
        raise UsageError(f"{exc.filename or args.input}: {exc.strerror or exc}") from exc
    _emit(report.to_dict(), args.json, lambda _o: report.text())
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Publish a bag's messages with their recorded spacing (nodes.mcap_replay)."""
    from density_planner_ros.nodes.mcap_replay import (
        options_from_args,
        replay,
        stats_text,
    )
    opts = options_from_args(args)
    try:
        opts.validate()
        stats = replay(opts)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    _emit(stats.to_dict(), args.json, lambda _o: stats_text(stats))
    return 0


def cmd_bag_eval(args: argparse.Namespace) -> int:
    """Recompute every recorded plan's risk and compare with the online report and the run."""
    from density_planner_ros.bag.reader import BagError
    from density_planner_ros.analysis.bag_eval import (
        bad_events_text,
        evaluate_bag,
        write_outputs,
    )
    if args.samples is not None:
        _check_samples(args.samples)
    for flag, v in (("--rtol", args.rtol), ("--atol", args.atol)):
        if not (math.isfinite(v) and v >= 0):
            raise UsageError(f"{flag} must be a finite number >= 0, got {v:g}")
    _check_out_dir(args.out)          # before the evaluation, not after it
    try:
        ev = evaluate_bag(args.file, estimator=args.estimator, samples=args.samples,
                          seed=args.seed, flow=args.flow, kinds=args.kinds, rtol=args.rtol,
                          atol=args.atol, progress=not (args.quiet or args.json),
                          namespace=args.namespace)
    except BagError as exc:
        raise UsageError(str(exc)) from exc
    if ev.bag_info.get("bad_events"):
        print(f"density-planner bag-eval: warning: {bad_events_text(ev.bag_info)}",
              file=sys.stderr)
    files = write_outputs(ev, args.out)
    out = ev.to_dict()
    out["files"] = files
    _emit(out, args.json, lambda o: ev.table() + "\nwrote " + ", ".join(o["files"].values()))
    return 0 if ev.reproduced else 3


# ----------------------------------------------------------------- ros2 stand-ins
def _add_ros_tools(sub: Any) -> None:
    """``topic echo``, ``bag info``, ``param get|set|list|describe``: the ``ros2`` verbs
    PyPI lacks, with ros2cli's flag names (implementation: cli/ros2.py). Usage
    errors are one line (exit 2)."""
    from density_planner_ros.cli import ros2 as rt

    def verbs(parser: argparse.ArgumentParser, dest: str) -> Any:
        rt.one_line_errors(parser)
        return parser.add_subparsers(dest=dest, required=True, metavar="verb",
                                     parser_class=rt.OneLineParser)

    def timeout(parser: argparse.ArgumentParser, what: str) -> None:
        parser.add_argument("--timeout", type=float, default=None, metavar="S", help=what)

    tp = sub.add_parser("topic", help="ros2 topic stand-in: echo")
    te = verbs(tp, "topic_verb").add_parser("echo", help="print the messages of a topic "
                                            "(YAML like ros2 topic echo, or JSON lines)")
    te.add_argument("topic_name", help="e.g. /scenario")
    te.add_argument("message_type", nargs="?", default=None,
                    help="e.g. std_msgs/msg/String (default: the type on the graph)")
    te.add_argument("--once", action="store_true", help="print the first message and exit")
    timeout(te, "stop after S s (and wait at most S s for the topic, default "
            f"{rt.DEFAULT_DISCOVERY_TIMEOUT:g} s); with --once and no message: exit 3")
    te.add_argument("--json", action="store_true", help="one JSON object per message and line")
    te.add_argument("--qos-profile", default="sensor_data",
                    help=f"preset to start from: {', '.join(rt.QOS_PRESETS)} "
                         "(default sensor_data)")
    te.add_argument("--qos-depth", type=int, default=None, metavar="N")
    te.add_argument("--qos-history", choices=rt.HISTORIES, default=None)
    te.add_argument("--qos-reliability", choices=rt.RELIABILITIES, default=None,
                    help="default: compatible with the publishers on the graph")
    te.add_argument("--qos-durability", choices=rt.DURABILITIES, default=None,
                    help="default: compatible with the publishers on the graph")
    te.add_argument("--field", default=None, help="print one field, e.g. pose.pose.position")
    te.add_argument("--full-length", "-f", action="store_true",
                    help="do not truncate long arrays and strings")
    te.add_argument("--truncate-length", "-l", type=int, default=rt.DEFAULT_TRUNCATE_LENGTH,
                    help=f"truncate arrays and strings to this length (default "
                         f"{rt.DEFAULT_TRUNCATE_LENGTH})")
    te.add_argument("--no-arr", action="store_true", help="do not print array fields")
    te.add_argument("--no-str", action="store_true", help="do not print string fields")
    te.add_argument("--flow-style", action="store_true", help="YAML flow style")
    te.set_defaults(func=rt.cmd_topic_echo)

    bp = sub.add_parser("bag", help="ros2 bag stand-in: info")
    bi = verbs(bp, "bag_verb").add_parser("info", help="summary of an MCAP bag (file or "
                                          "rosbag2 directory) like ros2 bag info")
    bi.add_argument("bag_path", help="a .mcap file or a rosbag2 bag directory")
    bi.add_argument("-t", "--topic-name", action="store_true", help="only the topic names")
    bi.add_argument("--json", action="store_true")
    bi.set_defaults(func=rt.cmd_bag_info_main)

    pp = sub.add_parser("param", help="ros2 param stand-in: get, set, list, describe")
    pv = verbs(pp, "param_verb")
    node_help = "node name, e.g. simulator or /ns/simulator"
    wait = f"wait up to S s for the node and each answer (default " \
           f"{rt.DEFAULT_DISCOVERY_TIMEOUT:g})"
    g = pv.add_parser("get", help="print a parameter's value")
    g.add_argument("node_name", help=node_help)
    g.add_argument("parameter_name")
    g.add_argument("--hide-type", action="store_true", help="print the value only")
    s = pv.add_parser("set", help="set a parameter (VALUE as YAML, in the parameter's type); "
                      "a refusal prints the node's reason and exits 3")
    s.add_argument("node_name", help=node_help)
    s.add_argument("parameter_name")
    s.add_argument("value", help="e.g. 2.0, true, '[1, 2]', text")
    ls = pv.add_parser("list", help="the names of a node's parameters")
    ls.add_argument("node_name", help=node_help)
    ls.add_argument("--param-prefixes", nargs="+", default=[], metavar="PREFIX")
    ls.add_argument("--param-type", action="store_true", help="print each parameter's type")
    ls.add_argument("--filter", default=None, help="only names matching this regex")
    de = pv.add_parser("describe", help="type, description and constraints of parameters")
    de.add_argument("node_name", help=node_help)
    de.add_argument("parameter_names", nargs="+")
    for verb in (g, s, ls, de):
        timeout(verb, wait)
        verb.add_argument("--json", action="store_true")
        verb.set_defaults(func=rt.cmd_param_main)


# ----------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="density-planner", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate-data", help="simulate labelled trajectories")
    g.add_argument("--system", choices=SYSTEMS, required=True)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--trajectories", type=int, default=None, help="default: from config")
    g.add_argument("--out", default=None, help="default: data/<system>_seed<seed>.npz")
    g.add_argument("--quiet", action="store_true")
    g.set_defaults(func=cmd_generate_data)

    t = sub.add_parser("train", help="train the flow/density network on CPU")
    t.add_argument("--system", choices=SYSTEMS, default=None)
    t.add_argument("--robot", default=None, help="a robot's name or robot file (one written "
                   "by identify included) instead of --system")
    t.add_argument("--data", default=None, help="an npz from generate-data (default: generate)")
    t.add_argument("--data-seed", type=int, default=0)
    t.add_argument("--arch", choices=ARCHES, default="time",
                   help="time: the paper's (e0, d, u, t) network; trajectory: all steps at once")
    t.add_argument("--epochs", type=int, default=60)
    t.add_argument("--batch-size", type=int, default=2048)
    t.add_argument("--max-lr", type=float, default=3e-3)
    t.add_argument("--hidden", type=int, default=128, help="units per hidden layer")
    t.add_argument("--layers", type=int, default=3, help="hidden layers")
    t.add_argument("--skip", choices=("none", "bilinear"), default="none",
                   help="bilinear: a linear path from (e0, d) x poly2(u_ref) beside the body "
                        "(all-steps networks)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=1,
                   help="torch threads; 1 is robust when other work shares the 2 cores")
    t.add_argument("--out", default=None, help="default: the shipped models/<system>.pt")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_train)

    i = sub.add_parser("model-info", help="print the metadata of the shipped checkpoints")
    i.add_argument("--system", choices=SYSTEMS, default=None)
    i.add_argument("--checkpoint", default=None)
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_model_info)

    c = sub.add_parser("calibrate", help="bound a checkpoint's position error on the operating "
                       "distribution and store it in the checkpoint (model_margin: auto)")
    c.add_argument("--system", choices=SYSTEMS, default=None)
    c.add_argument("--robot", default=None, help="a robot's name or robot file (one written "
                   "by identify included) instead of --system")
    c.add_argument("--checkpoint", default=None)
    c.add_argument("--arch", choices=ARCHES, default="trajectory",
                   help="which shipped checkpoint (ignored with --checkpoint)")
    c.add_argument("--draws", type=int, default=20_000)
    c.add_argument("--coverage", type=float, default=0.99)
    c.add_argument("--segments", type=int, default=3, help="chained segments per draw")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", default=None, help="default: rewrite the checkpoint in place")
    c.add_argument("--dry-run", action="store_true", help="measure, write nothing")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_calibrate)

    e = sub.add_parser("model-eval", help="accuracy of a checkpoint on fresh held-out data")
    e.add_argument("--system", choices=SYSTEMS, required=True)
    e.add_argument("--checkpoint", default=None)
    e.add_argument("--arch", choices=ARCHES, default="time",
                   help="which shipped checkpoint (ignored with --checkpoint)")
    e.add_argument("--seed", type=int, default=12345)
    e.add_argument("--trajectories", type=int, default=10000)
    e.add_argument("--json", action="store_true")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=cmd_model_eval)

    r = sub.add_parser("risk", help="collision risk of a scenario's reference plan")
    r.add_argument("--scenario", required=True)
    _add_robot(r)
    r.add_argument("--estimator", default=DEFAULT_ESTIMATOR,
                   help=f"one of {', '.join(ESTIMATORS)} (default {DEFAULT_ESTIMATOR})")
    r.add_argument("--samples", type=int, default=DEFAULT_SAMPLES)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--repeat", type=int, default=1, help="runs; compute_time_s is their median")
    r.add_argument("--flow", choices=FLOWS, default="network",
                   help="network: all-steps net (default); paper-network: (e0, d, u, t) net; "
                        "exact: the true closed loop")
    r.add_argument("--checkpoint", default=None)
    r.add_argument("--model-margin", default="auto",
                   help="obstacle inflation for the flow model's error: auto (the checkpoint's "
                        "calibrated per-step bound; 0 for the exact flow) or metres")
    r.add_argument("--confidence", type=float, default=0.95,
                   help="confidence of the one-sided upper bounds (default 0.95)")
    r.add_argument("--no-resimulate", dest="resimulate", action="store_false",
                   help="point estimates from the flow model alone (default: the samples "
                        "inside an inflated obstacle are re-simulated on the true closed loop)")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_risk)

    gt = sub.add_parser("ground-truth", help="true-system Monte Carlo of a scenario")
    gt.add_argument("--scenario", required=True)
    _add_robot(gt)
    gt.add_argument("-n", "--rollouts", type=int, default=1_000_000)
    gt.add_argument("--seed", type=int, default=0)
    gt.add_argument("--json", action="store_true")
    gt.add_argument("--quiet", action="store_true")
    gt.set_defaults(func=cmd_ground_truth)

    h = sub.add_parser("heatmap", help="PNGs of the estimated density (paper Fig. 3)")
    h.add_argument("--scenario", required=True)
    h.add_argument("--out", required=True)
    h.add_argument("--samples", type=int, default=2000)
    h.add_argument("--seed", type=int, default=0)
    h.add_argument("--flow", choices=FLOWS, default="network")
    h.add_argument("--checkpoint", default=None)
    h.set_defaults(func=cmd_heatmap)

    d = sub.add_parser("demo", help="run the four ROS nodes in closed loop to the goal")
    _add_robot(d, "system", "car", "the robot the nodes run")
    d.add_argument("--scenario", default=None,
                   help="world file or shipped name (default: config/worlds/<system>_default.yaml)")
    d.add_argument("--timeout", type=float, default=120.0, help="wall-clock seconds")
    d.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the run (default: $ROS_DOMAIN_ID or one from the pid)")
    d.add_argument("--png", default=None, help="picture of the run (default: demo_<system>.png)")
    d.add_argument("--estimator", default=None, help="risk estimator (default: node YAML)")
    d.add_argument("--seed", type=int, default=0, help="seed of the true robot's draws")
    d.add_argument("--execute-segments", type=int, default=None,
                   help="segments per verified plan before re-planning (0: whole plan)")
    d.add_argument("--rate", type=float, default=None, help="simulated s per wall s")
    d.add_argument("--use-sim-time", choices=("true", "false"), default="true",
                   help="the nodes run on the simulator's /clock (default true; false: on "
                        "the wall clock)")
    d.add_argument("--log-dir", default=None, help="node logs (default: a temporary directory)")
    d.add_argument("--namespace", default="", help="ROS namespace of the robot (r1: its "
                   "topics are /r1/scenario, ...), so several demos share one domain")
    d.add_argument("--bag", default=None,
                   help="record the run into this .mcap (default bags/<system>_last_run.mcap; "
                        "'none': do not record)")
    d.add_argument("--param", "-p", action="append", metavar="NODE:NAME=VALUE",
                   help="a node parameter, e.g. reference_planner:inflate=0.1 (repeatable)")
    d.add_argument("--map", choices=("office",), default=None,
                   help="office: the path monitor's loop on the shipped office occupancy map "
                        "(simulator, path_monitor, grid_navigator; docs/nav2_monitor.md)")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_demo)
    ev = sub.add_parser("evaluate", help="planning evaluation on random environments "
                                         "(paper Fig. 8)")
    ev.add_argument("--system", choices=SYSTEMS, required=True)
    ev.add_argument("--envs", type=int, default=None, help="environments (default: "
                    "config/evaluation.yaml, 20)")
    ev.add_argument("--seed", type=int, default=None,
                    help="environment seed (default: report_seed of the config, 1; a tuning "
                         "seed, 0, is marked as not held out)")
    ev.add_argument("--family", default=None,
                    help="environment family of the config's `families` (default passages: "
                         "obstacles beside the route near the start; paper: the paper's "
                         "random discs only)")
    ev.add_argument("--methods", nargs="+", default=None,
                    help="subset of: original d=0.1 d=0.2 d=1.0 dr=0.1 dr=0.2 reach ours "
                         "(any d=<m>, dr=<m>)")
    ev.add_argument("--rollouts", type=int, default=None,
                    help="true-system Monte Carlo rollouts per feasible plan (default 100000)")
    ev.add_argument("--estimator", default=None, help="risk estimator of reach/ours "
                    "(default: config/evaluation.yaml)")
    ev.add_argument("--samples", type=int, default=None,
                    help=f"estimator samples (default {DEFAULT_SAMPLES})")
    ev.add_argument("--flow", choices=("network", "exact"), default=None)
    ev.add_argument("--config", default=None, help="default: config/evaluation.yaml")
    ev.add_argument("--out", default=str(DATA_DIR / "evaluation"),
                    help="directory for <system>_evaluation.json, _table.md, _fig8.png")
    ev.add_argument("--report", default=None, metavar="JSON",
                    help="render the table and plot of a saved <system>_evaluation.json "
                         "again (after a change of the report's format) instead of running")
    ev.add_argument("--jobs", type=int, default=1,
                    help="worker processes on this machine (the report is the same for any "
                         "number; each worker loads its own model and NLP)")
    ev.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run the environments on a Dask cluster: local:N (N workers on "
                         "this machine) or a scheduler's address, tcp://host:8786 (the same "
                         "report as --jobs 1)")
    ev.add_argument("--json", action="store_true")
    ev.add_argument("--quiet", action="store_true")
    ev.set_defaults(func=cmd_evaluate)

    br = sub.add_parser("bag-repair", help="make a cut-short .mcap (recorder killed) whole")
    br.add_argument("input", help="the .mcap file")
    br.add_argument("output", nargs="?", default=None, help="default: rewrite INPUT in place")
    br.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    br.add_argument("--json", action="store_true")
    br.set_defaults(func=cmd_bag_repair)

    from density_planner_ros.nodes.mcap_replay import add_arguments as _replay_arguments
    rp = sub.add_parser("replay", help="publish a recorded .mcap (or rosbag2 MCAP bag) on ROS")
    _replay_arguments(rp)
    rp.set_defaults(func=cmd_replay)
    _add_ros_tools(sub)

    be = sub.add_parser("bag-eval", help="recompute the risks of a recorded run and compare "
                                         "with the online reports and the outcome")
    be.add_argument("file", help="the .mcap of a run (e.g. bags/car_demo.mcap)")
    be.add_argument("--estimator", default=None, help=f"one of {', '.join(ESTIMATORS)} "
                    "(default: each report's own estimator)")
    be.add_argument("--samples", type=int, default=None, help="default: each report's own")
    be.add_argument("--seed", type=int, default=0, help="estimator seed (the node's default 0)")
    be.add_argument("--flow", choices=FLOWS, default=None, help="default: each report's own")
    be.add_argument("--kinds", nargs="+", choices=("safe", "reference"),
                    default=["safe", "reference"], help="which plans: /safe_trajectory, "
                    "/reference_trajectory")
    be.add_argument("--rtol", type=float, default=1e-3, help="relative tolerance of 'agree'")
    be.add_argument("--atol", type=float, default=1e-9, help="absolute tolerance of 'agree'")
    be.add_argument("--namespace", default=None, help="the robot's namespace in the bag "
                    "(r1: its topics are /r1/scenario, ...); default: found from the bag's "
                    ".../scenario topic (needed when a bag holds several robots)")
    be.add_argument("--out", default=str(DATA_DIR / "bag_eval"),
                    help="directory for <bag>_eval.json and <bag>_eval.png")
    be.add_argument("--json", action="store_true")
    be.add_argument("--quiet", action="store_true")
    be.set_defaults(func=cmd_bag_eval)

    rr = sub.add_parser("record-runs", help="simulate a robot along random seeded references "
                        "and record each run as rosbag2 MCAP (/odom, /plan, /cmd_vel, /tf)")
    rr.add_argument("--robot", required=True, help="a robot's name (config/robots/) or "
                    "robot file, e.g. rpp_diffdrive or one written by identify")
    rr.add_argument("--runs", type=int, required=True)
    rr.add_argument("--out", required=True, help="directory for run_000.mcap, ...")
    rr.add_argument("--duration", type=float, default=20.0, help="seconds per run")
    rr.add_argument("--seed", type=int, default=0)
    rr.add_argument("--equal-stamps", action="store_true",
                    help="stamp every /plan pose with the path's time, as Nav2 does")
    rr.add_argument("--json", action="store_true")
    rr.add_argument("--quiet", action="store_true")
    rr.set_defaults(func=cmd_record_runs)

    idf = sub.add_parser("identify", help="fit a robot's closed loop from recorded runs and "
                         "write a robot file with an identified controller")
    idf.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 .mcap files")
    idf.add_argument("--out", required=True, help="the robot file (.yaml); the checkpoint "
                     "and the plot are written beside it")
    idf.add_argument("--base", default="car", help="robot whose kinematics, limits, time "
                     "step and boxes the identified one keeps (default car)")
    idf.add_argument("--odom-topic", default="/odom", help="nav_msgs/Odometry")
    idf.add_argument("--plan-topic", default="/plan", help="the reference: nav_msgs/Path "
                     "(stamped, or timed by the speed profile) or ReferenceTrajectory")
    idf.add_argument("--cmd-vel-topic", default="/cmd_vel")
    idf.add_argument("--tf-topic", default="/tf")
    idf.add_argument("--tf-static-topic", default="/tf_static")
    idf.add_argument("--nominal-speed", type=float, default=0.5,
                     help="speed profile of Paths without stamps [m/s]")
    idf.add_argument("--min-runs", type=int, default=4)
    idf.add_argument("--held-out", type=float, default=0.25, help="fraction of runs held out")
    idf.add_argument("--epochs", type=int, default=40)
    idf.add_argument("--hidden", type=int, default=32)
    idf.add_argument("--layers", type=int, default=2)
    idf.add_argument("--seed", type=int, default=0)
    idf.add_argument("--threads", type=int, default=1)
    idf.add_argument("--json", action="store_true")
    idf.add_argument("--quiet", action="store_true")
    idf.set_defaults(func=cmd_identify)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, ConfigError, FileNotFoundError) as exc:   # CheckpointError included
        print(f"density-planner {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
