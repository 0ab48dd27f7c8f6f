"""Identification of a closed loop from recorded runs: record-runs writes rosbag2 MCAP that
an independent reader (rosbags) reads back, identify recovers a known loop from a small
seeded bag set better than the naive paper-car model, and refuses bags that cannot support
a fit with one line naming the cause."""
from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest
import yaml

from density_planner_ros.analysis.identification import fitting, recordings, report
from density_planner_ros.analysis.recorded_runs import RunSettings, record_runs
from density_planner_ros.bag.reader import BagReader, export_rosbag2_dir
from density_planner_ros.bag.writer import BagWriter
from density_planner_ros.cli.main import main
from density_planner_ros.core.density.calibration import position_error
from density_planner_ros.core.model.config import load_robot, load_system_config
from density_planner_ros.core.model.identified import ControllerWeights
from density_planner_ros.core.model.systems import IdentifiedSystem, TrackingSystem

CAR = load_system_config("car")
#: The "unknown" loop: Kanayama with gains other than the paper car's 2/4/4.
SOFT = replace(CAR, gains={"k1": 0.8, "k2": 1.5, "k3": 2.0})
REFERENCE = recordings.Topics(plan="/reference_trajectory")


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
    rep = report.identify(soft_runs, out, topics=REFERENCE,
                          settings=fitting.FitSettings(epochs=30), progress=False)
    return out, rep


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
    d = fitting.fitted_disturbances(TrackingSystem(SOFT), runs, CAR.horizon)
    per_run = [fitting.windows([r], CAR.horizon, CAR.horizon)[0].shape[0] for r in runs]
    truth = np.repeat([drawn(f)["disturbance"] for f in soft_runs], per_run, axis=0)
    assert np.max(np.abs(d - truth)) < 1e-3


def test_identified_divergence_is_the_exact_divergence_of_its_vector_field():
    rng = np.random.default_rng(0)
    w = ControllerWeights((rng.normal(size=(8, 5)), rng.normal(size=(2, 8))),
                          (rng.normal(size=8), rng.normal(size=2)), np.zeros(5),
                          np.full(5, 0.4), np.array([0.3, 0.5]), rng.normal(size=(2, 9)))
    system = IdentifiedSystem(CAR, w)
    e = rng.normal(size=(6, 3)) * 0.2
    d = rng.normal(size=(6, 2)) * 0.05
    u = np.column_stack([rng.uniform(0, 2, 6), rng.uniform(-1, 1, 6)])
    h, fd = 1e-6, np.zeros(6)
    for i in range(3):
        step = np.zeros(3)
        step[i] = h
        fd += (system.error_dynamics(e + step, d, u)[:, i]
               - system.error_dynamics(e - step, d, u)[:, i]) / (2 * h)
    assert np.allclose(system.divergence(e, d, u), fd, atol=1e-7)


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
