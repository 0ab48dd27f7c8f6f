"""Identification of a closed loop from recorded runs: record-runs writes rosbag2 MCAP that
an independent reader (rosbags) reads back, identify recovers a known loop from a small
seeded bag set better than the naive paper-car model, and refuses bags that cannot support
a fit with one line naming the cause."""
from __future__ import annotations

import hashlib
import json
import re
from dataclasses import replace

import numpy as np
import pytest
import yaml

from density_planner_ros.analysis.identification import disturbances, fitting, recordings, report
from density_planner_ros.analysis.recorded_runs import RunSettings, record_runs
from density_planner_ros.bag.reader import BagReader, export_rosbag2_dir
from density_planner_ros.bag.writer import BagWriter
from density_planner_ros.cli.main import main
from density_planner_ros.core.density.calibration import position_error
from density_planner_ros.core.model.config import load_robot, load_system_config
from density_planner_ros.core.model.identified import ControllerWeights
from density_planner_ros.core.model.systems import (IdentifiedLagSystem, IdentifiedSystem,
                                                    TrackingSystem, identified_command)

CAR = load_system_config("car")
#: The "unknown" loop: Kanayama with gains other than the paper car's 2/4/4.
SOFT = replace(CAR, gains={"k1": 0.8, "k2": 1.5, "k3": 2.0})
REFERENCE = recordings.Topics(plan="/reference_trajectory")


def fd_divergence(system: TrackingSystem, e: np.ndarray, d: np.ndarray, u: np.ndarray,
                  h: float = 1e-6) -> np.ndarray:
    """The trace of the error dynamics' Jacobian by central differences (the reference)."""
    fd = np.zeros(e.shape[0])
    for i in range(e.shape[1]):
        step = np.zeros(e.shape[1])
        step[i] = h
        fd += (system.error_dynamics(e + step, d, u)[:, i]
               - system.error_dynamics(e - step, d, u)[:, i]) / (2 * h)
    return fd


def drawn(path) -> dict:
    return json.loads(BagReader(path).metadata()["run"][0]["drawn"])


@pytest.fixture(scope="module")
def soft_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("soft_runs")
    return record_runs(TrackingSystem(SOFT), 8, out, seed=3,
                       settings=RunSettings(duration_s=8.0), progress=False)


@pytest.fixture(scope="module")
def identified(soft_runs, tmp_path_factory):
    out = tmp_path_factory.mktemp("robot") / "soft.yaml"
    # the Kanayama loop moves with its command: the kinematic fit, without an actuator state
    rep = report.identify(soft_runs, out, topics=REFERENCE,
                          settings=fitting.FitSettings(epochs=30, actuator_lag=False),
                          progress=False)
    return out, rep


@pytest.fixture(scope="module")
def lagged_runs(tmp_path_factory):
    """Runs of the pure pursuit with its actuator lag and a truncated-Gaussian disturbance
    (a noise the identification's uniform box does not assume)."""
    out = tmp_path_factory.mktemp("lagged_runs")
    rpp = replace(load_robot("rpp_diffdrive"), disturbance_model="truncated_gaussian",
                  disturbance_bounds=(0.075, 0.075)).validate()
    return record_runs(TrackingSystem(rpp), 12, out, seed=4,
                       settings=RunSettings(duration_s=8.0), progress=False)


@pytest.fixture(scope="module")
def lagged_fits(lagged_runs, tmp_path_factory):
    """The lagged runs identified with the actuator state and without it."""
    out = tmp_path_factory.mktemp("lagged_robot")
    fits = {}
    for lag in (True, False):
        path = out / f"rpp_{'lag' if lag else 'kinematic'}.yaml"
        fits[lag] = path, report.identify(
            lagged_runs, path, topics=REFERENCE,
            settings=fitting.FitSettings(epochs=15, actuator_lag=lag), progress=False)
    return fits


def test_recorded_runs_read_back_with_rosbags(soft_runs, tmp_path):
    from rosbags.highlevel import AnyReader
    bag = export_rosbag2_dir(soft_runs[0], tmp_path / "bag")
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        plan = next(c for c in reader.connections if c.topic == "/plan")
        _, _, raw = next(reader.messages(connections=[plan]))
        path = reader.deserialize(raw, plan.msgtype)
    steps = round(8.0 / CAR.dt)
    assert counts["/odom"] == steps + 1 and counts["/cmd_vel"] == steps
    assert counts["/tf"] == steps + 1 and counts["/reference_trajectory"] == 1
    stamps = [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in path.poses]
    assert len(stamps) == steps + 1
    assert np.allclose(np.diff(stamps), CAR.dt * 1e9)


def test_errors_are_measured_through_tf_against_the_timed_reference(soft_runs):
    """The odometry is in a frame offset from the plan's: the error at step 0 is the drawn
    initial error only if the bag's map -> odom transform was applied."""
    runs, record = recordings.read_bag(soft_runs[0], CAR, REFERENCE)
    assert len(runs) == 1 and not record.skipped and runs[0].timing == "reference trajectory"
    assert np.allclose(runs[0].errors[0], drawn(soft_runs[0])["initial_error"], atol=1e-9)
    stamped, _ = recordings.read_bag(soft_runs[0], CAR)
    assert stamped[0].timing == "stamps"
    assert np.allclose(stamped[0].errors[0], drawn(soft_runs[0])["initial_error"], atol=1e-9)


def test_equal_stamps_are_timed_by_the_speed_profile(tmp_path):
    files = record_runs(TrackingSystem(SOFT), 1, tmp_path, seed=5,
                        settings=RunSettings(duration_s=4.0, equal_stamps=True), progress=False)
    runs, _ = recordings.read_bag(files[0], CAR)
    assert runs[0].timing == "speed profile"


def test_disturbance_fit_recovers_each_runs_drawn_disturbance(soft_runs):
    runs, _ = recordings.read_runs(soft_runs, CAR, REFERENCE)
    d = disturbances.fitted_disturbances(TrackingSystem(SOFT), runs, CAR.horizon)
    per_run = [fitting.windows([r], CAR.horizon, CAR.horizon)[0].shape[0] for r in runs]
    truth = np.repeat([drawn(f)["disturbance"] for f in soft_runs], per_run, axis=0)
    assert np.max(np.abs(d - truth)) < 1e-3


def random_controller(rng: np.random.Generator) -> ControllerWeights:
    """An identified controller with random weights: one tanh layer of 8 and a linear part."""
    return ControllerWeights((rng.normal(size=(8, 5)), rng.normal(size=(2, 8))),
                             (rng.normal(size=8), rng.normal(size=2)), np.zeros(5),
                             np.full(5, 0.4), np.array([0.3, 0.5]), rng.normal(size=(2, 9)))


def test_identified_divergence_is_the_exact_divergence_of_its_vector_field():
    rng = np.random.default_rng(0)
    w = random_controller(rng)
    system = IdentifiedSystem(CAR, w)
    e = rng.normal(size=(6, 3)) * 0.2
    d = rng.normal(size=(6, 2)) * 0.05
    u = np.column_stack([rng.uniform(0, 2, 6), rng.uniform(-1, 1, 6)])
    assert np.allclose(system.divergence(e, d, u), fd_divergence(system, e, d, u), atol=1e-7)


def test_a_saturated_identified_command_keeps_the_divergence_exact():
    """Where the identified command saturates at its range it no longer varies with e: the
    divergence drops those derivatives, and central differences away from the clip's kink
    agree."""
    rng = np.random.default_rng(1)
    w = random_controller(rng)
    system = IdentifiedSystem(CAR, w)
    e = rng.normal(size=(40, 3)) * 0.3
    u = np.column_stack([rng.uniform(0.2, 1.8, 40), rng.uniform(-0.8, 0.8, 40)])
    d = np.zeros((40, 2))
    free = identified_command(w, e, u)
    # saturate about a third of each channel's commands
    system.command_bounds = np.quantile(free, [1 / 6, 5 / 6], axis=0)
    clipped = identified_command(w, e, u, system.command_bounds)
    assert np.all(clipped >= system.command_bounds[0]) and np.all(
        clipped <= system.command_bounds[1])
    inside = np.all((free > system.command_bounds[0]) & (free < system.command_bounds[1]), -1)
    assert np.array_equal(clipped[inside], free[inside])       # bitwise inside the range
    far = np.min(np.abs(free[:, None, :] - system.command_bounds[None]), axis=(1, 2)) > 1e-3
    assert far.sum() > 20 and (~inside[far]).sum() > 5
    assert np.allclose(system.divergence(e[far], d[far], u[far]),
                       fd_divergence(system, e[far], d[far], u[far]), atol=1e-6)
    unsaturated = IdentifiedSystem(CAR, w)
    assert not np.allclose(system.divergence(e[far & ~inside], d[far & ~inside], u[far & ~inside]),
                           unsaturated.divergence(e[far & ~inside], d[far & ~inside],
                                                  u[far & ~inside]))


def test_an_identified_robots_training_data_stays_bounded_from_its_box_corners(lagged_fits):
    """The identified commands saturate at the range of the fitting runs' own commands (a
    quarter of their span past it): from the training box's corners, where the MLP
    extrapolates, the identified closed loop stays within what a unicycle with those
    commands can reach in a horizon, so a network can be trained on it."""
    from density_planner_ros.core.density import dataset
    path, rep = lagged_fits[True]
    cfg = load_robot(path)
    low, high = np.asarray(cfg.identified["command_range"])
    assert np.all(low < high)
    data = dataset.generate(cfg, 2000, 0, progress=False)
    assert np.isfinite(data.e).all() and np.isfinite(data.logr).all()
    box, dbox = np.asarray(cfg.training.error_box), np.asarray(cfg.training.disturbance_box)
    u_top = np.maximum(np.abs(cfg.control_low), np.abs(cfg.control_high))
    # the actuators move between their start (u_ref + e0) and the clipped command, so their
    # error to u_ref stays within the start's box or the range's distance from u_ref
    act = np.maximum(box[3:], np.maximum(np.abs(low), np.abs(high)) + u_top)
    assert np.all(np.abs(data.e[..., 3:]) <= act + 1e-5)
    # the robot's speed is its actuator's plus d, the reference's at most u_top: the
    # position error grows by at most their sum over the horizon
    v_robot = np.maximum(u_top[0] + box[3], np.abs([low[0], high[0]]).max()) + dbox[0]
    reach = np.hypot(box[0], box[1]) + (v_robot + u_top[0]) * cfg.horizon * cfg.dt
    assert np.hypot(data.e[..., 0], data.e[..., 1]).max() <= reach + 1e-5


def test_identified_divergence_with_lookahead_features_is_exact():
    """With the look-ahead features (curvatures to reference points ahead, in the MLP's
    inputs and the linear part) the divergence is still the exact trace of the field's
    Jacobian, against central differences."""
    rng = np.random.default_rng(2)
    look = np.array([[0.3, 0.0], [0.0, 0.6]])
    w = ControllerWeights((rng.normal(size=(8, 9)), rng.normal(size=(2, 8))),
                          (rng.normal(size=8), rng.normal(size=2)), np.zeros(9),
                          np.full(9, 0.4), np.array([0.3, 0.5]), rng.normal(size=(2, 15)) * 0.1,
                          look)
    system = IdentifiedSystem(CAR, w)
    e = rng.normal(size=(6, 3)) * 0.1
    d = rng.normal(size=(6, 2)) * 0.05
    u = np.column_stack([rng.uniform(0.2, 2, 6), rng.uniform(-1, 1, 6)])
    # Richardson's extrapolation of central differences: the curvatures' third derivatives
    # are large near the robot, so plain differences err by ~1e-5
    fd = (4 * fd_divergence(system, e, d, u, h=1e-5) - fd_divergence(system, e, d, u, h=2e-5)) / 3
    assert np.allclose(system.divergence(e, d, u), fd, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("hidden", [0, 1, 2])
def test_a_controller_at_one_fixed_control_commands_what_the_general_one_does(hidden):
    """A segment's rollout evaluates the controller at one reference control
    (``ControllerWeights.at_control``, its u_ref-only parts folded once): the commands
    match the general evaluation to rounding, with and without hidden layers, at rest and
    moving, and a rollout through it is the rollout of the general command."""
    rng = np.random.default_rng(4)
    look = np.array([[0.3, 0.0], [0.5, 0.0], [0.0, 0.6]])
    widths = [11] + [8] * hidden + [2]
    w = ControllerWeights(tuple(rng.normal(size=(b, a)) for a, b in zip(widths, widths[1:])),
                          tuple(rng.normal(size=b) for b in widths[1:]),
                          rng.normal(size=11) * 0.1, rng.uniform(0.2, 0.6, 11),
                          np.array([0.3, 0.5]), rng.normal(size=(2, 18)) * 0.1, look)
    e = rng.normal(size=(50, 3)) * np.array([0.2, 0.2, 0.5])
    for u in ([0.0, 0.4], [0.8, 0.0], [1.2, -0.7]):
        general, _ = w.correction(e, np.tile(u, (50, 1)))
        fixed = w.at_control(np.array(u)).correction(e)
        assert np.allclose(fixed, general, rtol=1e-12, atol=1e-12)
        assert np.max(np.abs(general)) > 0.1                    # not a vanishing output
    cfg = replace(CAR, controller="identified", gains={},
                  initial_std=CAR.initial_std + (0.02, 0.02),
                  identified={"checkpoint": "x.pt", "sha256": "0", "extra_state": ["e_v", "e_w"],
                              "actuator_lag": [0.08, 0.12]})
    system = TrackingSystem(cfg, w)
    e0 = rng.normal(size=(20, 5)) * 0.05
    d = rng.normal(size=(20, 2)) * 0.02
    rows = np.tile([0.9, 0.3], (20, 1))            # a row each: the general evaluation
    shared, _ = system.error_flow(e0, d, np.array([0.9, 0.3]), 30, density=False)
    apart, _ = system.error_flow(e0, d, rows, 30, density=False)
    assert np.allclose(shared, apart, rtol=1e-10, atol=1e-12)


def test_lookahead_curvature_is_the_pure_pursuits_at_its_lookahead():
    """The look-ahead feature at the pure pursuit's own look-ahead is its curvature
    (config/robots/rpp_diffdrive.yaml: 0.3 m below 0.5 m/s), minus the reference's:
    the package's pure pursuit as the independent reference."""
    from density_planner_ros.core.model.identified import lookahead_curvatures
    rpp = TrackingSystem(load_robot("rpp_diffdrive"))
    rng = np.random.default_rng(3)
    e = rng.normal(size=(20, 3)) * np.array([0.05, 0.05, 0.1])
    u = np.column_stack([rng.uniform(0.1, 0.45, 20), rng.uniform(-0.5, 0.5, 20)])
    k, _ = lookahead_curvatures(e, u, np.array([[0.3, 0.0]]))
    cmd = rpp.command(e, u)
    unregulated = np.abs(cmd[:, 1] / cmd[:, 0]) * rpp.min_turn_radius < 1
    assert unregulated.sum() > 10
    assert np.allclose((k[:, 0] + u[:, 1] / u[:, 0])[unregulated],
                       (cmd[:, 1] / cmd[:, 0])[unregulated], rtol=1e-9)


def test_identify_recovers_an_unknown_kanayama_loop_better_than_the_paper_car(soft_runs,
                                                                              identified):
    """On the held-out runs, from each 10th step: the identified model's 50-step open-loop
    prediction is within 60 % of the paper car's distance to the true loop, and its
    prediction of the recorded errors beats the paper car's at every horizon from 5 steps."""
    out, rep = identified
    config = load_robot(out)
    system = TrackingSystem(config)
    assert isinstance(system, IdentifiedSystem)
    runs, _ = recordings.read_runs(soft_runs, CAR, REFERENCE)
    _, held = fitting.split_runs(runs, 0.25, 0)
    e, u = fitting.windows(held, CAR.horizon, 10)
    truth = fitting.predict(TrackingSystem(SOFT), e[:, 0], u)[-1]

    def rmse(s):
        return float(np.sqrt(np.mean(position_error(
            CAR, fitting.predict(s, e[:, 0], u)[-1], truth) ** 2)))

    assert rmse(system) < 0.6 * rmse(TrackingSystem(CAR))
    q = rep["held_out_prediction"]
    for k in ("5", "10", "25", "50"):
        assert q["identified"][k]["position_rmse"] < q["naive"][k]["position_rmse"]
    assert 0 <= rep["noise_model"]["held_out_coverage"] <= 1
    assert config.disturbance_bounds == tuple(rep["noise_model"]["bounds"])


def test_robot_file_names_its_bags_and_checkpoint(soft_runs, identified):
    out, rep = identified
    data = yaml.safe_load(out.read_text())
    assert data["controller"] == "identified"
    ckpt = out.parent / data["identified"]["checkpoint"]
    assert hashlib.sha256(ckpt.read_bytes()).hexdigest() == data["identified"]["sha256"]
    bags = {b["path"]: b for b in data["identification"]["bags"]}
    for f in soft_runs:
        assert bags[str(f)]["sha256"] == hashlib.sha256(f.read_bytes()).hexdigest()
        assert bags[str(f)]["runs"] == 1
    assert data["identification"]["topics"]["reference"] == "/reference_trajectory"
    assert (out.parent / (out.stem + "_fit.png")).stat().st_size > 0

def test_a_changed_controller_checkpoint_is_refused(identified, tmp_path):
    import shutil
    out, _ = identified
    robot = tmp_path / out.name
    shutil.copy(out, robot)
    ckpt = tmp_path / out.with_suffix(".pt").name
    ckpt.write_bytes(out.with_suffix(".pt").read_bytes() + b"\0")
    with pytest.raises(ValueError, match="sha256 differs"):
        TrackingSystem(load_robot(robot))


@pytest.mark.parametrize("commands,keyword", [
    ([[0.0, -1.0]], "must be [[v, omega] low"),
    ([[0.0, "fast"], [2.0, 1.0]], "command_range[0] entries must be numbers"),
    ([[0.0, 1.0], [2.0, -1.0]], "low row must be below the high row"),
])
def test_a_robot_file_with_a_bad_command_range_is_refused_naming_it(identified, tmp_path,
                                                                    commands, keyword):
    import shutil
    out, _ = identified
    robot = tmp_path / out.name
    shutil.copy(out.with_suffix(".pt"), tmp_path / out.with_suffix(".pt").name)
    data = yaml.safe_load(out.read_text())
    assert len(data["identified"]["command_range"]) == 2     # identify wrote one
    data["identified"]["command_range"] = commands
    robot.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=re.escape(f"identified.{keyword}")
                       if keyword.startswith("command_range") else re.escape(keyword)):
        load_robot(robot)


# ------------------------------------------------------------------------ refusals
def _refusal(capsys, argv) -> str:
    code = main(["identify", "--quiet", *map(str, argv)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    return err


def test_identify_refuses_a_bag_without_odometry(tmp_path, soft_runs, capsys):
    bag = tmp_path / "plan_only.mcap"
    with BagWriter(bag) as w:
        for raw, msg in BagReader(soft_runs[0]).decoded(["/plan"]):
            w.write_fields("/plan", "nav_msgs/msg/Path", {"header": {"frame_id": "map"}},
                           raw.log_time)
    err = _refusal(capsys, [bag, "--out", tmp_path / "r.yaml"])
    assert "no odometry" in err and "/odom" in err


def test_identify_refuses_a_bag_without_reference(tmp_path, soft_runs, capsys):
    bag = tmp_path / "odom_only.mcap"
    with BagWriter(bag) as w:
        for raw in BagReader(soft_runs[0]).messages(["/odom"]):
            if "/odom" not in w.channels:
                w.add_topic("/odom", "nav_msgs/msg/Odometry")
            w.write("/odom", raw.data, raw.log_time)
    err = _refusal(capsys, [bag, "--out", tmp_path / "r.yaml"])
    assert "no reference" in err and "/plan" in err


def test_identify_refuses_a_single_run(tmp_path, soft_runs, capsys):
    err = _refusal(capsys, [soft_runs[0], "--out", tmp_path / "r.yaml"])
    assert "fewer than 4 runs: 1 usable run in 1 bag" in err


def test_identify_refuses_straight_lines_only(tmp_path, capsys):
    files = record_runs(TrackingSystem(SOFT), 4, tmp_path, seed=1,
                        settings=RunSettings(duration_s=2.0, turn_fraction=0.0),
                        progress=False)
    err = _refusal(capsys, [*files, "--out", tmp_path / "r.yaml"])
    assert "not enough excitation: the references never turn" in err


def test_identify_refuses_one_speed_only(tmp_path, capsys):
    files = record_runs(TrackingSystem(SOFT), 4, tmp_path, seed=1,
                        settings=RunSettings(duration_s=2.0, speed_low=0.3, speed_high=0.3),
                        progress=False)
    err = _refusal(capsys, [*files, "--out", tmp_path / "r.yaml", "--plan-topic",
                            "/reference_trajectory"])
    assert "not enough excitation: one speed only" in err


def test_record_runs_drives_a_lagged_pure_pursuit(tmp_path):
    """Any robot file's closed loop records: the pure pursuit's /cmd_vel is its command,
    which its lagged actuators (the /odom twist) follow a step later and smoothed."""
    rpp = load_robot("rpp_diffdrive")
    files = record_runs(TrackingSystem(rpp), 1, tmp_path, seed=2,
                        settings=RunSettings(duration_s=3.0), progress=False)
    reader = BagReader(files[0])
    cmd = np.array([[m.linear.x, m.angular.z] for _, m in reader.decoded(["/cmd_vel"])])
    odom = np.array([[m.twist.twist.linear.x, m.twist.twist.angular.z]
                     for _, m in reader.decoded(["/odom"])])[:-1]
    assert np.max(np.abs(cmd - odom)) > 1e-3
    # the lag: a' = (u_c - a) / lag, so a_{k+1} - a_k = dt / lag (u_c,k - a_k) (+ d, constant)
    lag = rpp.gains["actuator_lag"]
    d = np.asarray(drawn(files[0])["disturbance"])
    a = odom - d
    assert np.allclose(a[1:] - a[:-1], rpp.dt / lag * (cmd[:-1] - a[:-1]), atol=1e-9)
    runs, _ = recordings.read_bag(files[0], CAR)
    assert np.allclose(runs[0].errors[0], drawn(files[0])["initial_error"][:3], atol=1e-9)


def test_train_and_calibrate_an_identified_robot(identified, tmp_path):
    """train --robot FILE learns the identified loop's flow beside the file and names it in
    the robot file; the robot's network flow then loads, and calibrate --robot measures it
    against the identified closed loop (the exact flow of its model)."""
    import shutil

    from density_planner_ros.core.density import dataset
    from density_planner_ros.core.density.flow import make_flow
    out, _ = identified
    robot = tmp_path / out.name
    shutil.copy(out, robot)
    shutil.copy(out.with_suffix(".pt"), tmp_path / out.with_suffix(".pt").name)
    cfg = load_robot(robot)
    data = dataset.generate(cfg, 600, 0, progress=False)
    assert np.allclose(data.e[:, 1], TrackingSystem(cfg).error_flow(
        data.e0[:, None].astype(float)[:, 0], data.d, data.u, 1)[0][1], atol=1e-6)
    data.save(tmp_path / "data.npz")
    assert main(["train", "--robot", str(robot), "--data", str(tmp_path / "data.npz"),
                 "--arch", "trajectory", "--epochs", "1", "--hidden", "16", "--layers", "1",
                 "--quiet"]) == 0
    trained = load_robot(robot)
    assert trained.network["trajectory"].hidden == 16
    assert make_flow("network", trained).model.net.hidden == 16
    assert main(["calibrate", "--robot", str(robot), "--draws", "100", "--segments", "1",
                 "--dry-run", "--json"]) == 0


def test_an_identified_robots_resimulation_band_leaves_out_its_identification_margin(
        identified):
    """The obstacles a check inflates carry the whole margin (the network's error plus the
    identified model's error to the robot); the band in which a sample is re-simulated on
    the identified loop carries the network's part only: re-simulating on that loop cannot
    remove its own error to the robot. For a robot that was not identified the band is the
    margin."""
    from density_planner_ros.core.model.identified import identification_margin
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.risk.plan_geometry import PlanGeometry
    from density_planner_ros.core.world.scenario import build_scenario
    out, _ = identified
    cfg = load_robot(out)
    L = cfg.horizon
    ident = identification_margin(cfg, L)
    assert ident is not None and ident.max() > 0.005
    network_part = np.full((2, L), 0.01)
    for robot, margins, band in ((cfg, ident + network_part, network_part),
                                 (CAR, network_part, network_part)):
        sc = build_scenario(robot, [0.0, 0.0, 0.0], [[1.0, 0.0], [1.0, 0.2]], L,
                            [{"center": [0.6, 0.3], "radius": 0.1}])
        geo = PlanGeometry(sc, make_flow("exact", robot), margins)
        rows = np.minimum(np.arange(2), 1)
        np.testing.assert_allclose(np.sqrt(geo.r2[..., 0]), 0.1 + margins[rows], rtol=1e-6)
        np.testing.assert_allclose(np.sqrt(geo.r2_band[..., 0]), 0.1 + band[rows], rtol=1e-6)
        np.testing.assert_allclose(np.sqrt(geo.r2_deflated[..., 0]), 0.1 - band[rows],
                                   rtol=1e-6)


def test_identified_lagged_loop_predicts_lagged_runs_better_than_the_kinematic_fit(
        lagged_fits):
    """On held-out runs of a lagged robot, the fit with the actuator state (the odometry's
    twist) predicts the recorded errors better than the kinematic-only fit at every horizon
    from 5 steps, and finds lags near the robot's (0.1 s)."""
    (lag_file, lag_rep), (_, kin_rep) = lagged_fits[True], lagged_fits[False]
    for k in ("5", "10", "25", "50"):
        assert (lag_rep["held_out_prediction"]["identified"][k]["position_rmse"]
                < kin_rep["held_out_prediction"]["identified"][k]["position_rmse"])
    cfg = load_robot(lag_file)
    assert isinstance(TrackingSystem(cfg), IdentifiedLagSystem)
    assert cfg.error_names == ("e_x", "e_y", "e_theta", "e_v", "e_w")
    tau = np.asarray(cfg.identified["actuator_lag"])
    assert np.all(np.abs(tau - 0.1) < 0.03), tau


def test_identified_lag_state_starts_with_the_spread_the_actuators_had(lagged_runs,
                                                                       lagged_fits):
    """The actuator state's default initial std is the spread, over the fitting runs, of the
    measured controls minus each run's measured disturbance minus the reference's at the
    first step: what the simulator drew as the actuators' initial error (bag metadata), the
    disturbance drawn apart, as the identified loop draws them."""
    path, rep = lagged_fits[True]
    cfg = load_robot(path)
    fit_bags = {(r["bag"], r["reference"]) for r in rep["runs"] if not r["held_out"]}
    drawn_first = np.array([drawn(f)["initial_error"][3:]
                            for f in lagged_runs if (str(f), 0) in fit_bags])
    assert len(drawn_first) == rep["fit"]["fit_runs"]
    assert np.allclose(cfg.initial_std[3:], drawn_first.std(axis=0), rtol=1e-3, atol=1e-6)
    assert cfg.initial_std[:3] == CAR.initial_std


def test_identified_lag_divergence_is_the_trace_of_its_jacobian():
    """div g of the lagged identified loop equals the finite-difference trace of its error
    dynamics over all five coordinates."""
    rng = np.random.default_rng(1)
    w = random_controller(rng)
    cfg = replace(CAR, controller="identified", gains={},
                  initial_std=CAR.initial_std + (0.02, 0.02),
                  identified={"checkpoint": "x.pt", "sha256": "0", "extra_state": ["e_v", "e_w"],
                              "actuator_lag": [0.08, 0.12]})
    system = TrackingSystem(cfg, w)
    assert isinstance(system, IdentifiedLagSystem)
    e = rng.normal(size=(6, 5)) * 0.2
    d = rng.normal(size=(6, 2)) * 0.05
    u = np.column_stack([rng.uniform(0, 2, 6), rng.uniform(-1, 1, 6)])
    assert np.allclose(system.divergence(e, d, u), fd_divergence(system, e, d, u), atol=1e-6)
    # and the rollout is the Euler step of those dynamics: exactly for the actuator state,
    # to second order in dt for the kinematic error (the world-frame step's)
    es, _ = system.error_flow(e, d, u, 1)
    euler = e + cfg.dt * system.error_dynamics(e, d, u)
    assert np.allclose(es[1, :, 3:], euler[:, 3:], atol=1e-12)
    assert np.allclose(es[1, :, :3], euler[:, :3], atol=10 * cfg.dt ** 2)


def test_identified_margin_is_the_held_out_residual_and_missing_one_refuses(lagged_fits,
                                                                           tmp_path):
    """The exact flow of an identified robot carries the held-out residual as its margin
    (first segment: steps 1..L, chained: L+1..2L); a robot file without that record gets
    no margin, so an 'auto' check is refused, never passed."""
    from density_planner_ros.core.density.flow import make_flow
    from density_planner_ros.core.risk import make_estimator
    from density_planner_ros.core.world.scenario import build_scenario
    path, rep = lagged_fits[True]
    cfg = load_robot(path)
    H = cfg.horizon
    residual = np.asarray(rep["noise_model"]["held_out_residual_bound"])
    assert residual.shape == (2 * H,) and np.all(residual[5:] > 0)
    m = make_flow("exact", cfg).margin(H)
    assert np.array_equal(m, np.stack([residual[:H], residual[H:]]))
    sc = build_scenario(cfg, [0, 0, 0], [[1.0, 0.2], [0.8, -0.2]], H,
                        [{"center": [0.6, 0.4], "radius": 0.1}])
    r = make_estimator("importance", samples=200, seed=0).estimate(sc, make_flow("exact", cfg))
    assert r.valid and r.model_margin == pytest.approx(residual.max())
    data = yaml.safe_load(path.read_text())
    del data["identified"]["residual_bound"]
    bare = tmp_path / path.name
    bare.write_text(yaml.safe_dump(data))
    (tmp_path / path.with_suffix(".pt").name).write_bytes(path.with_suffix(".pt").read_bytes())
    cfg = load_robot(bare)
    assert make_flow("exact", cfg).margin(H) is None
    sc = build_scenario(cfg, [0, 0, 0], [[1.0, 0.2]], H, [{"center": [0.6, 0.4], "radius": 0.1}])
    r = make_estimator("importance", samples=200, seed=0).estimate(sc, make_flow("exact", cfg))
    assert not r.valid and "calibrated error margin" in r.reason


def _world_xy(e: np.ndarray) -> np.ndarray:
    """World position of the robot whose error (in its own frame) to the origin's reference
    pose is e: p = -R(theta) e_xy with the robot's heading theta = -e_theta."""
    c, s = np.cos(-e[:, 2]), np.sin(-e[:, 2])
    return -np.column_stack([c * e[:, 0] - s * e[:, 1], s * e[:, 0] + c * e[:, 1]])


def _start_conditioned_reference(system, runs, d, length, coverage, std, sigma):
    """The start-conditioned bound by direct loops: per run, every start whose kinematic
    error's Mahalanobis norm is >= sigma, its window predicted alone from the actuators' own
    state (the twist minus the run's disturbance), the world distance of the world positions
    (:func:`_world_xy`); per step the ceil((n + 1) coverage)-th smallest of the runs'
    largest errors, or their largest."""
    scores = []
    for r, run in enumerate(runs):
        rec = run.lag_errors()
        start = rec - np.concatenate([np.zeros(3), d[r]])
        starts = [s for s in range(run.steps - length + 1)
                  if np.sqrt(np.sum((rec[s, :3] / np.asarray(std[:3])) ** 2)) >= sigma]
        if not starts:
            continue
        worst = np.zeros(length)
        for s in starts:
            pred = fitting.predict(system, start[s][None], run.u_ref[None, s:s + length],
                                   d[r][None])[1:, 0, :3]
            gap = np.hypot(*(_world_xy(pred) - _world_xy(rec[s + 1:s + length + 1])).T)
            worst = np.maximum(worst, gap)
        scores.append(worst)
    n = len(scores)
    k = int(np.ceil((n + 1) * coverage))
    columns = np.sort(np.array(scores), axis=0)
    return columns[k - 1] if k <= n else columns[-1], n


@pytest.mark.parametrize("coverage,sigma", [(0.5, 0.0), (0.95, 2.0)])
def test_start_conditioned_margin_matches_a_direct_loop_and_bounds_the_robot_file(
        lagged_runs, lagged_fits, tmp_path, coverage, sigma):
    """The identified robot's margin where the model is least trusted: per held-out run its
    worst window from a start >= the threshold, then the conformal order statistic over runs
    (with few runs, their largest) -- equal to a direct loop over runs and starts; the robot
    file's margin is its maximum with the typical windows' quantile, and measuring it again
    from the bags reproduces the file's margin exactly."""
    path, rep = lagged_fits[True]
    cfg = load_robot(path)
    system = TrackingSystem(cfg)
    settings = fitting.settings_from_dict(rep["fit"]["settings"])
    runs, _ = recordings.read_runs(lagged_runs, CAR, REFERENCE)
    _, held = fitting.split_runs(runs, settings.held_out, settings.seed)
    d = disturbances.command_disturbances(held, cfg.identified["actuator_lag"], cfg.dt)
    L = 2 * cfg.horizon
    bound, record = disturbances.start_conditioned_bound(system, held, d, L, coverage,
                                                    cfg.initial_std, sigma)
    reference, n = _start_conditioned_reference(system, held, d, L, coverage,
                                                cfg.initial_std, sigma)
    # every start counts at 0 sigma (the order statistic), one run at least at 2 (the largest)
    assert record["start_sigma_met"] and record["runs"] == n >= (len(held) if sigma == 0 else 1)
    assert np.allclose(bound, reference, rtol=1e-9, atol=1e-12)
    noise = rep["noise_model"]
    stored = np.asarray(noise["held_out_residual_bound"])
    assert np.array_equal(stored, np.maximum(noise["typical_residual_bound"],
                                             noise["start_conditioned_residual_bound"]))
    assert np.array_equal(stored, np.asarray(cfg.identified["residual_bound"]))
    if (coverage, sigma) == (settings.coverage, settings.margin_start_sigma):
        assert np.allclose(noise["start_conditioned_residual_bound"], bound, rtol=1e-12)
    copy = tmp_path / path.name
    copy.write_text(path.read_text())
    (tmp_path / path.with_suffix(".pt").name).write_bytes(path.with_suffix(".pt").read_bytes())
    report.remeasure_margin(copy, lagged_runs, REFERENCE)
    assert np.allclose(load_robot(copy).identified["residual_bound"], stored, rtol=1e-12)


def test_disturbance_shape_quantile_and_kurtosis_match_scipys_truncated_normal():
    """The truncated-Gaussian model's |d| quantiles and kurtosis are scipy's truncnorm's at
    +-DISTURBANCE_CUT (an independent implementation); the uniform's are p and 9/5."""
    from scipy.stats import truncnorm, uniform
    from density_planner_ros.core.model.uncertainty import (DISTURBANCE_CUT,
                                                            disturbance_abs_quantile,
                                                            disturbance_kurtosis)
    c = DISTURBANCE_CUT
    for p in (0.5, 0.9, 0.975):
        # |z| <= x with probability p: the symmetric distribution's (1 + p) / 2 quantile
        assert disturbance_abs_quantile("truncated_gaussian", p) == pytest.approx(
            truncnorm.ppf((1 + p) / 2, -c, c) / c, rel=1e-9)
        assert disturbance_abs_quantile("uniform", p) == pytest.approx(
            uniform.ppf((1 + p) / 2, -1, 2), rel=1e-12)
    assert disturbance_kurtosis("truncated_gaussian") == pytest.approx(
        3 + float(truncnorm.stats(-c, c, moments="k")), rel=1e-9)
    assert disturbance_kurtosis("uniform") == pytest.approx(3 + float(uniform.stats(moments="k")))


@pytest.mark.parametrize("shape", ["uniform", "truncated_gaussian"])
def test_disturbance_model_takes_the_shape_and_bounds_of_the_runs_disturbances(shape):
    """Disturbances drawn (by scipy, not the package) from either shape with bounds
    (0.05, 0.08), plus a small estimation noise: the fit names the shape they were drawn
    from and bounds within 10 % of the drawn ones, and the held-out runs lie inside its
    quantile as often as the coverage promises."""
    from scipy.stats import truncnorm
    rng = np.random.default_rng(5)
    bounds = np.array([0.05, 0.08])

    def draw(n: int) -> np.ndarray:
        if shape == "uniform":
            d = rng.uniform(-1, 1, size=(n, 2)) * bounds
        else:
            d = truncnorm.rvs(-3, 3, size=(n, 2), random_state=rng) * bounds / 3
        return d + rng.normal(scale=0.002, size=(n, 2))

    noise = disturbances.disturbance_model(draw(1000), draw(1000), coverage=0.95)
    assert noise["model"] == shape
    assert np.allclose(noise["bounds"], bounds, rtol=0.1), noise["bounds"]
    assert noise["held_out_coverage"] >= 0.9


def test_command_disturbances_recover_each_lagged_runs_drawn_disturbance(lagged_runs):
    """From a lagged robot's cmd_vel and odometry twist alone, through its lag, each run's
    disturbance is the one the recording drew (bag metadata: the independent reference)."""
    runs, _ = recordings.read_runs(lagged_runs, CAR, REFERENCE)
    assert fitting.commanded(runs)
    tau = load_robot("rpp_diffdrive").gains["actuator_lag"]
    d = disturbances.command_disturbances(runs, [tau, tau], CAR.dt)
    truth = np.array([drawn(f)["disturbance"] for f in lagged_runs])
    assert np.max(np.abs(d - truth)) < 1e-4


def test_initial_spread_widens_the_kinematic_starts_only():
    """A run recorded with ``initial_spread`` 2 starts from the same draw as one without,
    its kinematic error twice as far out, its actuator state and disturbance the same."""
    from density_planner_ros.analysis.recorded_runs import simulate_run
    rpp = TrackingSystem(load_robot("rpp_diffdrive"))
    runs = [simulate_run(rpp, np.random.default_rng([9, 0]), RunSettings(duration_s=1.0,
                                                                        initial_spread=f), 0)
            for f in (1.0, 2.0)]
    (e1, e2), (d1, d2) = ([np.asarray(r.drawn[k]) for r in runs]
                          for k in ("initial_error", "disturbance"))
    assert np.allclose(e2[:3], 2 * e1[:3], rtol=1e-12) and np.array_equal(e2[3:], e1[3:])
    assert np.array_equal(d1, d2)


def test_actuator_lags_are_the_recorded_robots(lagged_runs):
    """From cmd_vel and the odometry's twist alone, the least-squares lags are the pure
    pursuit's (0.1 s, config/robots/rpp_diffdrive.yaml) to 1e-3 s."""
    runs, _ = recordings.read_runs(lagged_runs, CAR, REFERENCE)
    tau = load_robot("rpp_diffdrive").gains["actuator_lag"]
    assert np.allclose(fitting.actuator_lags(runs, CAR.dt), [tau, tau], atol=1e-3)


def test_command_regression_predicts_held_out_commands(lagged_runs, lagged_fits):
    """The lagged fit is the regression of the recorded commands: on the held-out runs its
    command is within a tenth of the commands' spread (RMSE per channel), where the
    feedforward alone (v_ref cos e_theta, omega_ref) is not."""
    path, rep = lagged_fits[True]
    assert rep["fit"]["method"].startswith("command regression")
    runs, _ = recordings.read_runs(lagged_runs, CAR, REFERENCE)
    _, held = fitting.split_runs(runs, 0.25, 0)
    e = np.concatenate([r.errors[:r.steps] for r in held])
    u = np.concatenate([r.u_ref for r in held])
    c = np.concatenate([r.command for r in held])
    pred = identified_command(TrackingSystem(load_robot(path)).weights, e, u)
    ff = np.column_stack([u[:, 0] * np.cos(e[:, 2]), u[:, 1]])
    rmse = np.sqrt(np.mean((pred - c) ** 2, axis=0))
    assert np.all(rmse < 0.1 * c.std(axis=0)), (rmse, c.std(axis=0))
    assert np.any(np.sqrt(np.mean((ff - c) ** 2, axis=0)) > 0.1 * c.std(axis=0))


def test_lagged_identification_fits_the_commands_and_states_its_noise_source(lagged_fits):
    """With an actuator state the fit uses the recorded commands (the controller's output)
    and takes the runs' disturbances from them; the kinematic fit does neither."""
    _, rep = lagged_fits[True]
    assert rep["fit"]["commands_fitted"]
    assert "commands and twist" in rep["noise_model"]["kind"]
    _, rep = lagged_fits[False]
    assert not rep["fit"]["commands_fitted"]
    assert "windows" in rep["noise_model"]["kind"]
