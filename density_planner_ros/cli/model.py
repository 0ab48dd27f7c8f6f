"""The learned density: ``generate-data``, ``train``, ``model-info``, ``calibrate``,
``model-eval``.

``train`` and ``calibrate`` write to ``--out`` (default under data/models/) and refuse to
overwrite a shipped checkpoint or the models manifest without ``--force``: the shipped
files are what every node and test loads. Every module that imports torch is imported
inside the command, after the arguments and paths are checked.
"""
from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path
from typing import Any

import yaml

from density_planner_ros.cli.common import (DATA_DIR, UsageError, add_json, add_quiet,
                                            checked_out_file, emit, is_shipped_model_file,
                                            robot_arg, shipped_checkpoint)
from density_planner_ros.core.model.config import (SYSTEMS, SystemConfig, load_system_config,
                                                  read_yaml_file)
from density_planner_ros.core.model.names import ARCHITECTURES as ARCHES
from density_planner_ros.core.model.names import checkpoint_file

#: Where ``train`` and ``calibrate`` write unless ``--out`` says otherwise.
MODELS_OUT = DATA_DIR / "models"


def cmd_generate_data(args: argparse.Namespace) -> int:
    # torch: the dataset module builds torch tensors
    from density_planner_ros.core.density import dataset
    cfg = load_system_config(args.system)
    n = args.trajectories or cfg.training.trajectories
    out = Path(args.out) if args.out else DATA_DIR / f"{args.system}_seed{args.seed}.npz"
    data = dataset.generate(cfg, n, args.seed, progress=not args.quiet)
    data.save(out)
    print(f"wrote {n} {args.system} trajectories x {cfg.horizon} steps (seed {args.seed}) to {out}")
    return 0


def _load_or_generate(cfg: Any, path: str | None, seed: int, quiet: bool):
    from density_planner_ros.core.density import dataset   # torch
    if path:
        data = dataset.TrajectoryData.load(path)
        if data.system != cfg.system:
            raise UsageError(f"{path} holds {data.system} data, not {cfg.system}")
        return data
    return dataset.generate(cfg, cfg.training.trajectories, seed, progress=not quiet)


def _architecture_text(settings: Any, arch: str, horizon: int, skip: str) -> str:
    return (f"MLP {settings.layers}x{settings.hidden} ReLU, "
            + ("input (e0, d, u_ref, t)" if arch == "time"
               else f"input (e0, d, u_ref), all {horizon} steps out")
            + (", bilinear skip" if skip == "bilinear" else ""))


def _train_out(args: argparse.Namespace, cfg: Any) -> Path:
    """Where ``train`` writes: ``--out``; a robot file's network beside the file; else
    data/models/<checkpoint name> (never the shipped models/ without ``--force``)."""
    name = checkpoint_file(cfg.system, args.arch)
    if args.out:
        out = Path(args.out)
    elif args.robot and cfg.base_dir is not None:
        out = Path(args.robot).parent / name
    else:
        out = MODELS_OUT / name
    return checked_out_file(out, args.force, "train")


def cmd_train(args: argparse.Namespace) -> int:
    if (args.system is None) == (args.robot is None):
        raise UsageError("give one of --system and --robot")
    cfg = load_system_config(robot_arg(args.robot) if args.robot else args.system)
    out = _train_out(args, cfg)
    if args.data and not Path(args.data).is_file():
        raise UsageError(f"--data {args.data} does not exist")
    # torch: training, the checkpoint format and the calibration's network flow
    import torch

    # local: torch (argument errors answer before it loads)
    from density_planner_ros.core.density import network, training
    from density_planner_ros.core.density.calibration import calibrate
    from density_planner_ros.core.density.flow import NetworkFlow
    t0 = time.perf_counter()
    data = _load_or_generate(cfg, args.data, args.data_seed, args.quiet)
    timing = {"data_s": time.perf_counter() - t0}
    n_val = cfg.training.validation if len(data) == cfg.training.trajectories else max(1, len(data) // 5)
    train_data, val_data = data.subset(slice(0, len(data) - n_val)), data.subset(slice(len(data) - n_val, None))
    settings = training.TrainSettings(epochs=args.epochs, seed=args.seed, threads=args.threads,
                                      arch=args.arch, batch_size=args.batch_size,
                                      max_lr=args.max_lr, hidden=args.hidden,
                                      layers=args.layers, skip=args.skip)
    net, metrics = training.train(cfg, train_data, val_data, settings, progress=not args.quiet)
    meta = {"data_seed": data.seed, "train_seed": settings.seed, "epochs": settings.epochs,
            "batch_size": settings.batch_size, "max_lr": settings.max_lr,
            "architecture": _architecture_text(settings, args.arch, cfg.horizon, args.skip),
            "torch": str(torch.__version__), "validation": metrics}
    timing["train_s"] = metrics["train_time_s"]
    model = network.LoadedModel(net, cfg.system, cfg.to_dict(), meta, None, "")
    t0 = time.perf_counter()
    meta["calibration"] = calibrate(NetworkFlow(model, cfg), cfg, seed=args.data_seed)
    timing["calibrate_s"] = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    network.save_checkpoint(out, net, cfg, meta)
    _update_manifest(out)
    network.load_checkpoint(out, cfg)  # what we ship must pass the loader that guards it
    if args.robot and cfg.base_dir is not None and out.resolve().parent == Path(cfg.base_dir):
        _name_network(Path(args.robot), args.arch, out.name, settings)
    print(json.dumps({"checkpoint": str(out), **metrics,
                      "calibration_max_bound_m": meta["calibration"]["max_bound"],
                      "timing": timing}, indent=2))
    return 0


def _name_network(robot: Path, arch: str, checkpoint: str, settings: Any) -> None:
    """Record a network trained beside a robot file in its ``network`` section (the file's
    leading comment lines kept), so the robot's checks find it."""
    lines = robot.read_text(encoding="utf-8").splitlines(keepends=True)
    header = "".join(itertools.takewhile(lambda line: line.startswith("#"), lines))
    data = read_yaml_file(robot, "robot")
    data.setdefault("network", {})[arch] = {"checkpoint": checkpoint, "hidden": settings.hidden,
                                            "layers": settings.layers, "skip": settings.skip}
    SystemConfig.from_dict(data, robot.resolve().parent)   # still a valid robot file
    robot.write_text(header + yaml.safe_dump(data, sort_keys=False), encoding="utf-8")


def _update_manifest(path: Path) -> None:
    """A checkpoint written into the shipped models/ directory (``--force``) is recorded in
    its manifest."""
    from density_planner_ros.core.density import network   # torch
    if is_shipped_model_file(path):
        network.write_manifest(path.resolve().parent)


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Measure a checkpoint's position error against the exact closed loop on the operating
    distribution and store the per-step bound in its metadata (core.density.calibration)."""
    if args.draws < 100 or not 0.5 <= args.coverage < 1:
        raise UsageError("--draws must be >= 100 and --coverage in [0.5, 1)")
    if (args.system is None) == (args.robot is None):
        raise UsageError("give one of --system and --robot")
    cfg = load_system_config(robot_arg(args.robot) if args.robot else args.system)
    if args.checkpoint:
        path = Path(args.checkpoint)
    else:
        path = cfg.checkpoint_path(args.arch) or shipped_checkpoint(cfg.system, args.arch)
    if not path.is_file():
        raise UsageError(f"--checkpoint {path} does not exist")
    out = None if args.dry_run else checked_out_file(
        args.out or MODELS_OUT / path.name, args.force, "calibrate")
    # torch: the checkpoint, the network flow and the calibration's rollouts
    from density_planner_ros.core.density import network
    # local: torch (argument errors answer before it loads)
    from density_planner_ros.core.density.calibration import calibrate
    from density_planner_ros.core.density.flow import NetworkFlow
    model = network.load_checkpoint(path, cfg)
    record = calibrate(NetworkFlow(model, cfg), cfg, draws=args.draws, coverage=args.coverage,
                       segments=args.segments, seed=args.seed)
    if out is not None:
        meta = dict(model.metadata)
        meta["calibration"] = record
        out.parent.mkdir(parents=True, exist_ok=True)
        # the checkpoint's own config (its training box) is kept, never today's YAML
        network.save_checkpoint(out, model.net, model.config, meta)
        _update_manifest(out)
        network.load_checkpoint(out, cfg)
    record = {"checkpoint": str(out or path), "written": out is not None, **record}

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
                + "".join(f"\n  plans at >= {r['min_speed']:g} m/s on every segment "
                          f"({r['draws']} draws): largest {1e3 * r['max_bound']:.2f} mm"
                          for r in o.get("by_min_speed", []))
                + ("" if not o["written"] else f"; written to {o['checkpoint']}"))

    emit(record, args.json, text)
    return 0


def _model_entry(model: Any, path: Path) -> dict[str, Any]:
    cal = model.metadata.get("calibration") or {}
    valid_cal = bool(cal) and cal.get("fingerprint") == model.fingerprint
    return {"path": str(path), "sha256": model.sha256, "provenance": model.provenance,
            "calibration_valid": valid_cal,
            "calibration_max_bound_m": cal.get("max_bound") if valid_cal else None,
            "system": model.system, "arch": model.net.arch,
            "dims": {"error": model.net.error_dim, "disturbance": model.net.disturbance_dim,
                     "control": model.net.control_dim},
            "config": model.config, "metadata": model.metadata}


def _model_info_text(o: dict[str, Any]) -> str:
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


def cmd_model_info(args: argparse.Namespace) -> int:
    systems = [args.system] if args.system else list(SYSTEMS)
    jobs = ([(s, "given") for s in systems] if args.checkpoint
            else [(s, a) for s in systems for a in ARCHES])
    if args.checkpoint and not Path(args.checkpoint).is_file():
        raise UsageError(f"--checkpoint {args.checkpoint} does not exist")
    from density_planner_ros.core.density.network import load_checkpoint   # torch
    out: dict[str, Any] = {}
    for system, arch in jobs:
        path = Path(args.checkpoint) if args.checkpoint else shipped_checkpoint(system, arch)
        model = load_checkpoint(path, load_system_config(system))
        out[f"{system}/{model.net.arch}"] = _model_entry(model, path)
    emit(out, args.json, _model_info_text)
    return 0


def cmd_model_eval(args: argparse.Namespace) -> int:
    path = Path(args.checkpoint) if args.checkpoint else shipped_checkpoint(args.system, args.arch)
    if not path.is_file():
        raise UsageError(f"--checkpoint {path} does not exist")
    # torch: the checkpoint, the data set and the evaluation
    from density_planner_ros.core.density import dataset, training
    # local: torch (argument errors answer before it loads)
    from density_planner_ros.core.density.network import load_checkpoint
    cfg = load_system_config(args.system)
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

    emit(metrics, args.json, text)
    return 0


# ----------------------------------------------------------------- parsers
SYSTEM_HELP = "robot model: car (x, y, theta) or hovercraft (x, y, z, theta)"


def _system(p: argparse.ArgumentParser, required: bool = True) -> None:
    if required:
        p.add_argument("--system", choices=SYSTEMS, required=True, help=SYSTEM_HELP)
    else:
        p.add_argument("--system", choices=SYSTEMS, default=None,
                       help=SYSTEM_HELP + " (default: both)")


def _system_or_robot(p: argparse.ArgumentParser) -> None:
    p.add_argument("--system", choices=SYSTEMS, default=None,
                   help=SYSTEM_HELP + " (default: none; give it or --robot)")
    p.add_argument("--robot", default=None, help="a robot's name or robot file (one written "
                   "by identify included) instead of --system (default: none)")


def _checkpoint(p: argparse.ArgumentParser, default_arch: str) -> None:
    p.add_argument("--checkpoint", default=None,
                   help="a .pt file (default: the shipped models/ checkpoint of --arch)")
    p.add_argument("--arch", choices=ARCHES, default=default_arch,
                   help="which shipped checkpoint: time = the paper's (e0, d, u, t) network, "
                        "trajectory = all steps at once (ignored with --checkpoint)")


def _out_checkpoint(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--out", default=None, help=f"where to write the {what} (default: "
                   f"{MODELS_OUT}/<checkpoint name>" + ("; with a robot file: beside it)"
                                                       if what == "checkpoint" else ")"))
    p.add_argument("--force", action="store_true",
                   help="allow --out to overwrite a shipped models/ checkpoint (and rewrite "
                        "the manifest)")


def add_parsers(sub: Any) -> None:
    g = sub.add_parser("generate-data", help="simulate labelled trajectories")
    _system(g)
    g.add_argument("--seed", type=int, default=0, help="random seed of the trajectories")
    g.add_argument("--trajectories", type=int, default=None,
                   help="how many (default: training.trajectories of config/<system>.yaml)")
    g.add_argument("--out", default=None, help="default: data/<system>_seed<seed>.npz")
    add_quiet(g)
    g.set_defaults(func=cmd_generate_data)

    t = sub.add_parser("train", help="train the flow/density network on CPU")
    _system_or_robot(t)
    t.add_argument("--data", default=None, help="an npz from generate-data (default: generate "
                   "it with --data-seed)")
    t.add_argument("--data-seed", type=int, default=0, help="seed of generated training data")
    t.add_argument("--arch", choices=ARCHES, default="time",
                   help="time: the paper's (e0, d, u, t) network; trajectory: all steps at once")
    t.add_argument("--epochs", type=int, default=60, help="training epochs")
    t.add_argument("--batch-size", type=int, default=2048, help="samples per step")
    t.add_argument("--max-lr", type=float, default=3e-3, help="peak learning rate (one cycle)")
    t.add_argument("--hidden", type=int, default=128, help="units per hidden layer")
    t.add_argument("--layers", type=int, default=3, help="hidden layers")
    t.add_argument("--skip", choices=("none", "bilinear"), default="none",
                   help="bilinear: a linear path from (e0, d) x poly2(u_ref) beside the body "
                        "(all-steps networks)")
    t.add_argument("--seed", type=int, default=0, help="seed of the initial weights and batches")
    t.add_argument("--threads", type=int, default=1,
                   help="torch threads; 1 is robust when other work shares the 2 cores")
    _out_checkpoint(t, "checkpoint")
    add_quiet(t)
    t.set_defaults(func=cmd_train)

    i = sub.add_parser("model-info", help="print the metadata of the shipped checkpoints")
    _system(i, required=False)
    i.add_argument("--checkpoint", default=None,
                   help="a .pt file (default: every shipped checkpoint)")
    add_json(i)
    i.set_defaults(func=cmd_model_info)

    c = sub.add_parser("calibrate", help="bound a checkpoint's position error on the operating "
                       "distribution and store it in a copy of the checkpoint "
                       "(model_margin: auto)")
    _system_or_robot(c)
    _checkpoint(c, "trajectory")
    c.add_argument("--draws", type=int, default=20_000, help="held-out draws (>= 100)")
    c.add_argument("--coverage", type=float, default=0.99, help="coverage of the bound, in "
                   "[0.5, 1)")
    c.add_argument("--segments", type=int, default=3, help="chained segments per draw")
    c.add_argument("--seed", type=int, default=0, help="seed of the draws")
    _out_checkpoint(c, "calibrated checkpoint")
    c.add_argument("--dry-run", action="store_true", help="measure, write nothing")
    add_json(c)
    c.set_defaults(func=cmd_calibrate)

    e = sub.add_parser("model-eval", help="accuracy of a checkpoint on fresh held-out data")
    _system(e)
    _checkpoint(e, "time")
    e.add_argument("--seed", type=int, default=12345,
                   help="seed of the held-out data (not the training data seed)")
    e.add_argument("--trajectories", type=int, default=10000, help="held-out trajectories")
    add_json(e)
    add_quiet(e)
    e.set_defaults(func=cmd_model_eval)
