"""``density-planner identify``: from bags to a robot file with an identified controller,
its checkpoint, a table and a plot of the fit's quality on held-out runs.

The robot file is the base robot's (the paper car's unless another is given: its
kinematics, limits, dt, horizon, initial uncertainty and training box) named after the file,
with the controller replaced: ``controller: identified`` (no gains), an ``identified`` section
naming the checkpoint beside the file (with its sha256) and the inputs the fit used, the
disturbance bounds of the fitted noise model, and an ``identification`` section with the
provenance (each bag's sha256, topics, time range and runs used; which runs were held out
and how each reference was timed) and the held-out quality figures.
"""
from __future__ import annotations

import datetime
import math
import re
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from density_planner_ros.analysis.identification import disturbances, fitting, recordings
from density_planner_ros.core.model.config import (IDENTIFIED_EXTRA_STATE, SystemConfig,
                                                   load_robot, load_system_config)
from density_planner_ros.core.model.identified import ControllerWeights, save_controller
from density_planner_ros.core.model.systems import (IdentifiedLagSystem, IdentifiedSystem,
                                                    TrackingSystem, identified_command)
from density_planner_ros.core.world.path_reference import SpeedProfile

#: What the identified controller reads: the fit's inputs, stated in the robot file.
INPUTS = ["e_x", "e_y", "e_theta", "v_ref", "omega_ref"]
#: What an identified actuator lag adds: its state, the measured controls (odometry twist).
LAG_INPUTS = ["v (odometry twist linear.x)", "omega (odometry twist angular.z)"]
#: How far past the commands the fitted controller gives on its fitting runs it may command,
#: as a fraction of their span on each side (:func:`command_range`).
COMMAND_MARGIN = 0.25


def lag_uncertainty(base: SystemConfig, runs: Sequence[recordings.Run], d: np.ndarray
                    ) -> dict[str, tuple[float, ...]]:
    """The actuator state's default initial std, its largest accepted one and its training
    box, from the data: the spread of the actuators' own (v - v_ref, omega - omega_ref) at
    the runs' first steps, the odometry's twist minus each run's disturbance ``d`` (a check
    starts where a recorded run would; the disturbance is drawn apart), its largest three
    times that, the box the larger of 5 sigma of the largest and the largest |e_v|, |e_w|
    the runs' twist reached (a reference's step moves the state by the step)."""
    first = np.array([r.lag_errors()[0, 3:] for r in runs]) - d
    std = np.maximum(first.std(axis=0), 1e-3)
    reached = np.abs(np.concatenate([r.lag_errors()[:, 3:] for r in runs])).max(axis=0)
    top = 3 * std
    box = np.maximum(base.truncation_sigma * top, reached)
    return {"initial_std": tuple(base.initial_std) + tuple(float(v) for v in std),
            "max_initial_std": None if base.max_initial_std is None else
            tuple(base.max_initial_std) + tuple(float(v) for v in top),
            "error_box": tuple(base.training.error_box) + tuple(float(v) for v in box)}


class _NoAliases(yaml.SafeDumper):
    """Writes a list the file names twice (the lags, the residual) out both times."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def command_range(weights: ControllerWeights, runs: Sequence[recordings.Run]
                  ) -> list[list[float]]:
    """``identified.command_range``: [[v, omega] low, [v, omega] high], the commands the
    fitted controller gives on its fitting runs' errors and references, widened by
    :data:`COMMAND_MARGIN` of their span on each side: where its commands saturate
    (:class:`~density_planner_ros.core.model.systems.IdentifiedSystem` says why)."""
    e = np.concatenate([r.errors[:-1] for r in runs])
    u_ref = np.concatenate([r.u_ref for r in runs])
    c = identified_command(weights, e, u_ref)
    low, high = c.min(axis=0), c.max(axis=0)
    pad = COMMAND_MARGIN * (high - low)
    return [[float(v) for v in low - pad], [float(v) for v in high + pad]]


def _loop(base: SystemConfig, out: Path, settings: fitting.FitSettings, log: dict[str, Any],
          commands: list[list[float]]) -> SystemConfig:
    """The robot being identified, named after ``out``, before its checkpoint is written
    (its ``identified`` section without the sha256); ``commands``: its command range."""
    name = re.sub(r"\W", "_", out.stem)
    name = name if re.match(r"[A-Za-z]", name) else f"robot_{name}"
    section: dict[str, Any] = {"checkpoint": out.with_suffix(".pt").name, "sha256": "",
                               "hidden": settings.hidden, "layers": settings.layers,
                               "inputs": INPUTS, "command_range": commands}
    if settings.actuator_lag:
        section.update(extra_state=list(IDENTIFIED_EXTRA_STATE),
                       actuator_lag=log["actuator_lag"], inputs=INPUTS + LAG_INPUTS)
    return replace(base, system=name, controller="identified", gains={}, identified=section)


def _inputs_record(section: dict[str, Any], lag: bool, commands: bool) -> dict[str, Any]:
    """What the fit read, what it did not, and where the initial uncertainty came from."""
    cmd = ["cmd_vel (the controller's output before the lag: fitted as a regression, and "
           "with the twist the runs' disturbances)"] if commands else []
    return {
        "inputs_used": section["inputs"] + ["odometry pose (interpolated at the reference's "
                                            "steps)"] + cmd,
        "inputs_not_used": (([] if lag else ["odometry twist"])
                            + ([] if commands else ["cmd_vel (counted per run, not fitted)"])
                            + ["pose/twist covariance"]),
        "initial_uncertainty_note": (
            "e_x, e_y, e_theta: the base robot's; e_v, e_w: the spread of the odometry's "
            "twist minus the run's disturbance minus the reference control at the fitting "
            "runs' first steps"
            if lag else "the base robot's")}


def identify(bags: Sequence[str | Path], out: str | Path, *, base: SystemConfig | None = None,
             topics: recordings.Topics = recordings.Topics(),
             profile: SpeedProfile = SpeedProfile(), min_runs: int = 4,
             settings: fitting.FitSettings = fitting.FitSettings(),
             progress: bool = True) -> dict[str, Any]:
    """Fit, measure and write ``out`` (the robot file), ``<out>.pt`` (the controller) and
    ``<out>_fit.png``; returns the report (also stored in the robot file)."""
    t0 = time.perf_counter()
    base = base or load_system_config("car")
    out = Path(out)
    runs, records = recordings.read_runs(bags, base, topics, profile, min_runs, progress)
    t_read = time.perf_counter() - t0
    fit_runs, held_runs = fitting.split_runs(runs, settings.held_out, settings.seed)
    weights, log = fitting.fit_controller(base, fit_runs, settings, progress)
    loop = _loop(base, out, settings, log, command_range(weights, fit_runs))
    section = dict(loop.identified)
    identified = (IdentifiedLagSystem if settings.actuator_lag else IdentifiedSystem)(loop, weights)
    naive = TrackingSystem(load_system_config("car"))
    H = base.horizon
    window = fitting.NOISE_WINDOW * H
    commands = settings.actuator_lag and fitting.commanded(runs)
    fit_d, held_d = (_disturbances(identified, rs, commands, window) for rs in (fit_runs, held_runs))
    d_source = ("from each run's commands and twist through the fitted lag" if commands
                else f"fitted per run on windows of {window} steps")
    uncertainty = lag_uncertainty(base, fit_runs, fit_d) if settings.actuator_lag else {}
    noise = disturbances.disturbance_model(fit_d, held_d, settings.coverage)
    residual, margin_record = margin(identified, held_runs, held_d, settings)
    noise.update(margin_record)
    quality = {"identified": fitting.prediction_errors(identified, held_runs, settings.horizons,
                                                       settings.stride),
               "naive": fitting.prediction_errors(naive, held_runs, settings.horizons,
                                                  settings.stride)}
    timings = sorted({r.timing for r in runs})
    checkpoint = out.with_suffix(".pt")
    sha = save_controller(checkpoint, weights, {"inputs": section["inputs"],
                                                "settings": fitting.settings_dict(settings)})
    box = np.maximum(np.asarray(base.training.disturbance_box), 2 * np.asarray(noise["bounds"]))
    observed = np.concatenate([r.lag_errors() if settings.actuator_lag else r.errors for r in runs])
    report = {
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "bags": [rec.to_dict() for rec in records],
        "topics": {"odom": topics.odom, "reference": topics.plan, "cmd_vel": topics.cmd_vel,
                   "tf": topics.tf, "tf_static": topics.tf_static},
        "runs": _run_rows(runs, held_runs),
        "timing": timings,
        "timing_note": ("some references were Paths without increasing stamps: they were "
                        "timed by the path monitor's speed profile (nominal speed "
                        f"{profile.nominal_speed:g} m/s), not by the robot's planner"
                        if "speed profile" in timings else "every reference carried its timing"),
        **_inputs_record(section, settings.actuator_lag, log["commands_fitted"]),
        "observed_error_range": {"min": observed.min(axis=0).tolist(),
                                 "max": observed.max(axis=0).tolist()},
        "fit": {**log, "settings": fitting.settings_dict(settings),
                "fit_runs": len(fit_runs), "held_out_runs": len(held_runs)},
        "noise_model": {"kind": f"constant additive (d_v, d_w) per rollout, {noise['model']} "
                                f"(its shape by the kurtosis of the runs' disturbances, "
                                f"{d_source})",
                        **noise},
        "held_out_prediction": quality,
        "naive_model": "the paper's car: Kanayama with gains "
                       f"{dict(load_system_config('car').gains)}, no disturbance",
        "compute_time_s": {"read": t_read, "total": time.perf_counter() - t0},
    }
    training = replace(base.training, disturbance_box=tuple(float(v) for v in box))
    if uncertainty:
        training = replace(training, error_box=uncertainty.pop("error_box"))
    config = replace(loop, disturbance_bounds=tuple(noise["bounds"]),
                     disturbance_model=noise["model"], network={},
                     training=training, **uncertainty,
                     identified={**section, "sha256": sha, "residual_bound": residual},
                     identification=report).validate()
    _write_robot_file(out, config)
    report["files"] = {"robot": str(out), "checkpoint": str(checkpoint),
                       "plot": str(plot(report, out.with_name(out.stem + "_fit.png"),
                                        fit_d, held_d))}
    return report


def _run_rows(runs: Sequence[recordings.Run], held_runs: Sequence[recordings.Run]
              ) -> list[dict[str, Any]]:
    """The report's line of each run: where it is in its bag, its timing, its role."""
    return [{"bag": r.bag, "reference": r.index, "start_ns": r.t0_ns,
             "end_ns": r.t_end_ns, "steps": r.steps, "timing": r.timing,
             "held_out": r in held_runs, "cmd_vel_messages": r.commands} for r in runs]


def _disturbances(system: TrackingSystem, runs: Sequence[recordings.Run], commands: bool,
                  window: int) -> np.ndarray:
    """Each run's constant disturbance: from its commands and twist through the fitted lag
    where the runs carry commands and the loop an actuator state, else fitted on its pose."""
    if commands:
        return disturbances.command_disturbances(runs, system.config.identified["actuator_lag"],
                                            system.config.dt)
    return disturbances.run_disturbances(system, runs, window)


def margin(identified: TrackingSystem, held_runs: Sequence[recordings.Run], held_d: np.ndarray,
           settings: fitting.FitSettings) -> tuple[list[float], dict[str, Any]]:
    """(the robot file's ``identified.residual_bound``, its record for the report): per step
    of two horizons (a plan's first segment and the one chained after it) the larger of
    the typical windows' residual quantile (:func:`disturbances.residual_bound`) and the
    start-conditioned bound (:func:`disturbances.start_conditioned_bound`): a check's upper
    bound inflates the obstacles by it, so it must hold where the model is least trusted,
    for the tail of the initial spread the rare events come from."""
    length = 2 * identified.config.horizon
    typical = disturbances.residual_bound(identified, held_runs, held_d, length, settings.coverage)
    conditioned, record = disturbances.start_conditioned_bound(
        identified, held_runs, held_d, length, settings.coverage,
        identified.config.initial_std, settings.margin_start_sigma)
    bound = [max(a, b) for a, b in zip(typical, conditioned)]
    return bound, {"held_out_residual_bound": bound, "typical_residual_bound": typical,
                   "start_conditioned_residual_bound": conditioned,
                   "start_conditioned": record}


def remeasure_margin(robot_file: str | Path, bags: Sequence[str | Path],
                     topics: recordings.Topics = recordings.Topics(),
                     profile: SpeedProfile = SpeedProfile()) -> dict[str, Any]:
    """Measure an identified robot file's margin (:func:`margin`) again from the bags it was
    identified on, the fit unchanged (the same held-out split by its stored settings), and
    rewrite the file with it; returns the margin's record."""
    robot_file = Path(robot_file)
    config = load_robot(robot_file)
    settings = fitting.settings_from_dict(config.identification["fit"]["settings"])
    runs, _ = recordings.read_runs(bags, load_system_config("car"), topics, profile,
                                   progress=False)
    _, held_runs = fitting.split_runs(runs, settings.held_out, settings.seed)
    identified = TrackingSystem(config)
    commands = settings.actuator_lag and fitting.commanded(runs)
    held_d = _disturbances(identified, held_runs, commands,
                           fitting.NOISE_WINDOW * config.horizon)
    bound, record = margin(identified, held_runs, held_d, settings)
    identification = dict(config.identification)
    identification["noise_model"] = {**identification["noise_model"], **record}
    _write_robot_file(robot_file, replace(config, identified={**config.identified,
                                                              "residual_bound": bound},
                                          identification=identification))
    return record


def _write_robot_file(out: Path, config: SystemConfig) -> None:
    """The robot file: a header saying where it came from, then the config's keys."""
    robot = config.to_dict()
    out.parent.mkdir(parents=True, exist_ok=True)
    header = ("# Robot file (docs/robots.md) written by density-planner identify: the "
              "unicycle's\n# kinematics with a controller identified from recorded runs "
              "(see 'identification').\n# It names no network until one is trained: "
              "density-planner train --robot FILE.\n")
    out.write_text(header + yaml.dump(robot, Dumper=_NoAliases, sort_keys=False),
                   encoding="utf-8")


def table(report: dict[str, Any]) -> str:
    """The held-out prediction errors per horizon, identified beside naive."""
    q = report["held_out_prediction"]
    lines = ["k-step open-loop prediction on held-out runs (position RMSE / p95 [mm], "
             "heading RMSE [mrad])",
             "| k | windows | identified RMSE | identified p95 | naive RMSE | naive p95 | "
             "identified heading | naive heading |",
             "|---|---|---|---|---|---|---|---|"]
    for k, a in q["identified"].items():
        b = q["naive"].get(k, {})
        lines.append(f"| {k} | {a['windows']} | {1e3 * a['position_rmse']:.2f} | "
                     f"{1e3 * a['position_p95']:.2f} | {1e3 * b.get('position_rmse', np.nan):.2f} | "
                     f"{1e3 * b.get('position_p95', np.nan):.2f} | "
                     f"{1e3 * a['heading_rmse']:.2f} | {1e3 * b.get('heading_rmse', np.nan):.2f} |")
    n = report["noise_model"]
    lines.append(f"noise model: {n.get('model', 'uniform')} (kurtosis {n.get('kurtosis', math.nan):.2f}), "
                 f"|d_v| <= {n['bounds'][0]:.4f} m/s, |d_w| <= {n['bounds'][1]:.4f} "
                 f"rad/s (target coverage {100 * n['coverage_target']:g}%); held-out coverage "
                 f"{100 * n['held_out_coverage']:.0f}% of {n['held_out_runs']} runs"
                 + (f"; position residual beyond it at step {len(n['held_out_residual_bound'])}"
                    f": {1e3 * n['held_out_residual_bound'][-1]:.1f} mm "
                    f"({100 * n['coverage_target']:g}% quantile)"
                    if n.get("held_out_residual_bound") else ""))
    if n.get("start_conditioned"):
        c, b = n["start_conditioned"], np.asarray(n["held_out_residual_bound"])
        lines.append(f"model margin (obstacle inflation of the upper bound): the larger of the "
                     f"typical windows' quantile and, from starts >= {c['start_sigma']:g} "
                     f"sigma ({c['windows']} windows of {c['runs']} held-out runs), the "
                     f"{c['statistic']} of each run's largest error; max "
                     f"{1e3 * b.max():.1f} mm, at steps 25/50/75/100: "
                     + "/".join(f"{1e3 * b[k - 1]:.1f}" for k in (25, 50, 75, 100) if k <= len(b))
                     + " mm")
    lines.append(f"runs: {report['fit']['fit_runs']} fitted, {report['fit']['held_out_runs']} "
                 f"held out; reference timing: {report['timing_note']}")
    return "\n".join(lines)


def plot(report: dict[str, Any], path: Path, fit_d: np.ndarray, held_d: np.ndarray) -> Path:
    """Prediction error per horizon (identified vs naive) and the fitted disturbances."""
    import matplotlib  # heavy optional dependency: only the plot needs it
    matplotlib.use("Agg")
    # local: matplotlib
    import matplotlib.pyplot as plt
    q = report["held_out_prediction"]
    ks = [int(k) for k in q["identified"]]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for name, style in (("identified", "o-"), ("naive", "s--")):
        rm = [1e3 * q[name][str(k)]["position_rmse"] for k in ks]
        p95 = [1e3 * q[name][str(k)]["position_p95"] for k in ks]
        a.plot(ks, rm, style, label=f"{name} RMSE")
        a.plot(ks, p95, style, alpha=0.4, label=f"{name} p95")
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_xlabel("prediction horizon k [steps]")
    a.set_ylabel("position error [mm]")
    a.set_title("held-out k-step open-loop prediction")
    a.legend(fontsize=8)
    bounds = report["noise_model"]["bounds"]
    b.scatter(fit_d[:, 0], fit_d[:, 1], s=8, label="fitting runs")
    b.scatter(held_d[:, 0], held_d[:, 1], s=12, marker="x", label="held-out runs")
    b.add_patch(plt.Rectangle((-bounds[0], -bounds[1]), 2 * bounds[0], 2 * bounds[1],
                              fill=False, color="k",
                              label=f"noise model bounds ({report['noise_model'].get('model', 'uniform')})"))
    b.set_xlabel("d_v [m/s]")
    b.set_ylabel("d_w [rad/s]")
    b.set_title(f"fitted disturbances (held-out coverage "
                f"{100 * report['noise_model']['held_out_coverage']:.0f}%)")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
