"""Robot files (config/robots/, docs/robots.md): the paper robots reproduce the recorded
estimates bitwise, and a robot file with a mistake is refused naming the field."""
from __future__ import annotations

import copy
import importlib.util
import json
from pathlib import Path

import pytest
import yaml

from density_planner_ros.core.model.config import ConfigError, load_robot

ROOT = Path(__file__).resolve().parents[1]


def _car() -> dict:
    return yaml.safe_load((ROOT / "config" / "robots" / "car.yaml").read_text())


def _load(tmp_path: Path, data: dict):
    file = tmp_path / "robot.yaml"
    file.write_text(yaml.safe_dump(data))
    return load_robot(str(file))


def test_paper_robots_reproduce_the_recorded_estimates_bitwise():
    """tools/paper_robot_estimates.py recorded, before the robot files existed, the
    estimates of every shipped scenario (network and exact flow), true-system rollouts
    and error-flow hashes; the robot files must give the same bits."""
    spec = importlib.util.spec_from_file_location("paper_robot_estimates",
                                                  ROOT / "tools" / "paper_robot_estimates.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    got = json.loads(json.dumps(tool.record(), default=tool._plain))
    want = json.loads((ROOT / "test" / "reference" / "paper_robot_estimates.json").read_text())
    assert tool.differences(got, want) == []
    # the comparison sees a changed bit
    got["scenarios"]["car_rare.yaml"]["importance/network"]["total_risk"] *= 1 + 2**-52
    assert tool.differences(got, want) == ["car_rare.yaml importance/network"]


def test_a_robot_file_loads_as_the_shipped_robot(tmp_path):
    by_name = load_robot("car")
    by_file = _load(tmp_path, _car())
    assert by_file.to_dict() == by_name.to_dict()
    assert by_name.error_names == ("e_x", "e_y", "e_theta")
    assert load_robot("hovercraft").error_names == ("e_x", "e_y", "e_z", "e_theta")
    # a robot file's checkpoints are found beside it; the shipped one's in models/
    assert by_file.checkpoint_path("trajectory") == tmp_path / "car_trajectory.pt"
    assert by_name.checkpoint_path("trajectory").name == "car_trajectory.pt"


def _set(path: str, value):
    def edit(d: dict) -> None:
        *head, last = path.split(".")
        for k in head:
            d = d[k]
        if value is KeyError:
            del d[last]
        else:
            d[last] = value
    return edit


MISTAKES = [
    # (edit, the field the refusal must name)
    (_set("controller", "mpc"), "controller: unknown controller 'mpc'"),
    (_set("kinematics", "boat"), "kinematics: unknown model 'boat'"),
    (_set("kinematics", ["unicycle"]), "kinematics: unknown model ['unicycle']"),
    (_set("control_high", [-1.0, 1.0]), "control_low must be below control_high"),
    (_set("control_low", [-0.5, -1.0]), "control_low: the reference speed must be >= 0"),
    (_set("gains.k2", -4.0), "gains.k2 entries must be >= 0"),
    (_set("gains.k3", 0.0), "gains entries must be > 0"),
    (_set("gains", {"k1": 1.0, "k2": 1.0}), "gains must be exactly"),
    (_set("dt", -0.02), "dt must be a positive number"),
    (_set("horizon", 0), "horizon must be a positive integer"),
    (_set("initial_std", [0.1, 0.1, -0.05]), "initial_std entries must be > 0"),
    (_set("initial_std", [0.1, 0.1]), "initial_std must have 3 entries"),
    (_set("disturbance_bounds", [0.05, -0.05]), "disturbance_bounds entries must be >= 0"),
    (_set("training.error_box", [0.4, 0.6, 0.35]),
     "training.error_box: e_x +-0.4 is too small for the default initial_std 0.1"),
    (_set("training.disturbance_box", [0.1, 0.01]),
     "training.disturbance_box: d_w +-0.01 is smaller than disturbance_bounds 0.05"),
    (_set("max_initial_std", [0.3, 0.05, 0.15]),
     "initial_std: e_y 0.1 exceeds max_initial_std 0.05"),
    (_set("footprint_radius", -0.1), "footprint_radius must be a number of metres"),
    (_set("initial_model", "laplace"), "initial_model: unknown model 'laplace'"),
    (_set("disturbance_model", "gaussian"), "disturbance_model: unknown model 'gaussian'"),
    (_set("truncation_sigma", 0.5), "truncation_sigma must be a number in [1, 10]"),
    (_set("network.trajectory.skip", "residual"), "network.trajectory.skip"),
    (_set("network.rnn", {"checkpoint": "x.pt"}), "network: unknown architecture 'rnn'"),
    (_set("network.time.checkpoint", KeyError), "network.time is missing 'checkpoint'"),
    (_set("training.error_box", KeyError), "training is missing 'error_box'"),
    (_set("dt", KeyError), "the robot file is missing 'dt'"),
    (_set("wheelbase", 0.3), "unknown robot file keys: ['wheelbase']"),
    (_set("dt", "fast"), "dt must be a number"),
    (_set("system", "my robot"), "system (the robot's name) must be a word"),
]


@pytest.mark.parametrize("edit,named", MISTAKES, ids=[m[1][:40] for m in MISTAKES])
def test_a_robot_file_with_a_mistake_is_refused_naming_the_field(tmp_path, edit, named):
    data = copy.deepcopy(_car())
    edit(data)
    with pytest.raises(ConfigError) as info:
        _load(tmp_path, data)
    assert named in str(info.value)
    assert "\n" not in str(info.value)


def test_an_unknown_robot_name_is_refused():
    with pytest.raises(ConfigError, match="unknown system 'boat': no robot file"):
        load_robot("boat")


def test_the_pure_pursuit_robot_file_builds_its_closed_loop():
    """rpp_diffdrive: a regulated pure pursuit with an actuator lag. Its error flow is the
    world-frame loop's (any reference pose), its divergence the finite differences of its
    error dynamics, and on a straight reference it settles where the speed gain balances
    the disturbance (e_x = -d_v / speed_gain)."""
    import numpy as np

    from density_planner_ros.core.model.systems import PurePursuitSystem, TrackingSystem
    cfg = load_robot("rpp_diffdrive")
    system = TrackingSystem(cfg)
    assert isinstance(system, PurePursuitSystem) and cfg.error_dim == 5
    rng = np.random.default_rng(5)
    e0 = rng.uniform(-0.3, 0.3, (100, 5)) * [1, 1, 1, 0.2, 0.2]
    d = rng.uniform(-0.05, 0.05, (100, 2))
    u = np.array([1.0, 0.4])
    es, logr = system.error_flow(e0, d, u, 50)
    q_ref = np.array([3.0, -2.0, 0.7])
    q, c = system.state_from_error(e0, q_ref), system.controller_state(e0, u)
    for _ in range(50):
        q, c, _ = system.closed_loop_step(q, c, q_ref, u, d)
        q_ref = system.euler_step(q_ref, u)
    np.testing.assert_allclose(system.error(q, q_ref), es[-1, :, :3], atol=1e-9)
    np.testing.assert_allclose(c - u, es[-1, :, 3:], atol=1e-9)
    h, div = 1e-6, np.zeros(100)
    for i in range(5):
        step = np.zeros(5)
        step[i] = h
        div += (system.error_dynamics(es[10] + step, d, u)[:, i]
                - system.error_dynamics(es[10] - step, d, u)[:, i]) / (2 * h)
    np.testing.assert_allclose(div, system.divergence(es[10], d, u), atol=1e-6)
    assert np.allclose(logr[-1], 50 * cfg.dt * 2 / cfg.gains["actuator_lag"])
    straight, _ = system.error_flow(e0, d, np.array([1.0, 0.0]), 500)
    np.testing.assert_allclose(straight[-1, :, 0], -d[:, 0] / cfg.gains["speed_gain"], atol=2e-3)
    np.testing.assert_allclose(straight[-1, :, 1:3], 0.0, atol=2e-2)
    # across a segment boundary the actuators keep their controls
    nxt = system.next_segment_errors(es[-1], u, np.array([0.5, 0.0]))
    np.testing.assert_allclose(nxt[:, 3:] + [0.5, 0.0], es[-1, :, 3:] + u)


def test_the_risk_command_checks_a_scenario_for_another_robot():
    """``--robot NAME|FILE`` (``--system`` its older spelling): the car's scenario checked
    for the pure-pursuit robot on its closed loop; a robot of other kinematics refused."""
    import subprocess
    import sys
    scenario = str(ROOT / "config" / "scenarios" / "car_rare.yaml")

    def run(*extra):
        return subprocess.run([sys.executable, "-m", "density_planner_ros.cli", "risk",
                               "--scenario", scenario, "--json", *extra],
                              capture_output=True, text=True, timeout=300)

    by_file = run("--robot", str(ROOT / "config" / "robots" / "rpp_diffdrive.yaml"),
                  "--flow", "exact")
    assert by_file.returncode == 0, by_file.stderr
    out = json.loads(by_file.stdout)
    assert out["valid"] and out["system"] == "rpp_diffdrive"
    assert json.loads(run("--robot", "rpp_diffdrive", "--flow", "exact").stdout) \
        ["total_risk"] == out["total_risk"]
    other = run("--system", "hovercraft")
    assert other.returncode == 2 and "kinematics differ" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1


def test_truncated_gaussian_disturbance_is_scipys_truncated_normal():
    """A robot file's ``disturbance_model: truncated_gaussian`` is Gaussian with std
    bound / 3, cut at the bound: its draws (directly and through the unit cube the
    importance estimator uses) and its log density are scipy's truncated normal."""
    from dataclasses import replace

    import numpy as np
    from scipy.stats import truncnorm

    from density_planner_ros.core.model.uncertainty import InitialUncertainty
    cfg = replace(load_robot("rpp_diffdrive"), disturbance_model="truncated_gaussian",
                  disturbance_bounds=(0.075, 0.075)).validate()
    unc = InitialUncertainty.from_config(cfg)
    b = np.asarray(cfg.disturbance_bounds)
    ref = truncnorm(-3.0, 3.0, scale=b / 3.0)
    _, d = unc.sample(200_000, np.random.default_rng(0))
    assert np.all(np.abs(d) <= b)
    assert np.allclose(d.std(axis=0), ref.std(), rtol=0.01)
    _, d_unit = unc.from_unit(unc.sample_unit(200_000, np.random.default_rng(1)))
    assert np.allclose(d_unit.std(axis=0), ref.std(), rtol=0.01)
    e0 = np.zeros((5, cfg.error_dim))
    dd = np.random.default_rng(2).uniform(-b, b, (5, 2))
    got = unc.log_density(e0, dd) - unc.log_density(e0, np.zeros_like(dd))
    want = (ref.logpdf(dd) - ref.logpdf(np.zeros_like(dd))).sum(axis=1)
    assert np.allclose(got, want, atol=1e-12)
    # normalised: the density integrates to one over the disturbance box
    z = np.random.default_rng(3).uniform(-b, b, (400_000, 2))
    mass = np.exp(unc.log_density(np.zeros((len(z), cfg.error_dim)), z)
                  - unc.log_density(np.zeros((1, cfg.error_dim)), np.zeros((1, 2))))
    lp0 = ref.logpdf(np.zeros(2)).sum()
    assert np.mean(mass) * np.exp(lp0) * np.prod(2 * b) == pytest.approx(1.0, rel=0.01)
