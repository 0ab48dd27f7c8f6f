"""The shipped flow/density checkpoints: accuracy on fresh data and safe loading."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from density_planner_ros.cli import main as cli_main
from density_planner_ros.core.density import dataset, training
from density_planner_ros.core.model.config import load_system_config
from density_planner_ros.core.model.names import checkpoint_file
from density_planner_ros.core.density.network import (ARCHITECTURES, CheckpointError, load_checkpoint,
                                              predict_errors_at, predict_trajectories)
from density_planner_ros.resources import share_path

HELD_OUT_SEED = 20261213  # never a training seed (those are recorded in the checkpoint)


@pytest.fixture(scope="module")
def shipped(request):
    return {(s, a): load_checkpoint(share_path("models", checkpoint_file(s, a)), load_system_config(s))
            for s in ("car", "hovercraft") for a in ARCHITECTURES}


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_shipped_network_predicts_held_out_trajectories(system_name, arch, shipped):
    model = shipped[(system_name, arch)]
    assert model.net.arch == arch
    cfg = load_system_config(system_name)
    assert model.metadata["data_seed"] != HELD_OUT_SEED
    data = dataset.generate(cfg, 400, HELD_OUT_SEED, progress=False)
    metrics = training.evaluate(model.net, data, cfg)
    for name, pct in metrics["state_rmse_percent_of_range"].items():
        assert pct <= 1.0, f"{name}: {pct:.3f}% of range"
    assert metrics["log_ratio_rmse"] <= 0.03


def test_initial_condition_is_exact(shipped):
    """t = 0 returns (e0, 0) by construction of the output layer."""
    net = shipped[("car", "time")].net
    x = torch.tensor([[0.1, -0.2, 0.05, 0.01, -0.02, 1.0, 0.3, 0.0]])
    out = net(x).detach().numpy()[0]
    np.testing.assert_allclose(out, [0.1, -0.2, 0.05, 0.0], atol=1e-7)


def test_both_architectures_agree(shipped, car_config, rng):
    """The all-steps network and the paper's network predict the same flow and density."""
    e0 = rng.uniform(-0.3, 0.3, size=(200, 3))
    d = rng.uniform(-0.05, 0.05, size=(200, 2))
    u = np.array([1.2, -0.4])
    a = predict_trajectories(shipped[("car", "time")].net, e0, d, u, 50, car_config.dt)
    b = predict_trajectories(shipped[("car", "trajectory")].net, e0, d, u, 50, car_config.dt)
    assert np.sqrt(np.mean((a[0] - b[0]) ** 2)) < 0.005
    assert np.sqrt(np.mean((a[1] - b[1]) ** 2)) < 0.03


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_errors_at_selected_steps_match_the_full_pass(shipped, hover_config, rng, arch):
    """The cheap path (only the requested steps' outputs) computes the same errors."""
    net = shipped[("hovercraft", arch)].net
    e0 = rng.uniform(-0.3, 0.3, size=(300, 4))
    d = rng.uniform(-0.05, 0.05, size=(300, 3))
    u = np.array([1.0, 0.2, -0.3])
    at = np.array([1, 7, 8, 30, 50])
    full, _ = predict_trajectories(net, e0, d, u, 50, hover_config.dt)
    part = predict_errors_at(net, e0, d, u, at, hover_config.dt, batch=128)
    assert part.shape == (300, 5, 4)
    np.testing.assert_allclose(part, full[:, at - 1], atol=2e-6)
    with pytest.raises(ValueError):
        predict_errors_at(net, e0, d, u, np.array([0, 3]), hover_config.dt)


def test_other_system_checkpoint_is_refused():
    with pytest.raises(CheckpointError, match="trained for system 'car', not 'hovercraft'"):
        load_checkpoint(share_path("models", "car.pt"), load_system_config("hovercraft"))


class _Exploit:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_pickle_payload_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    bad = tmp_path / "evil.pt"
    torch.save({"format": "x", "payload": _Exploit(marker)}, bad)
    with pytest.raises(CheckpointError, match="pickled objects"):
        load_checkpoint(bad, load_system_config("car"))
    assert not marker.exists()


def test_damaged_and_foreign_files_are_refused(tmp_path):
    good = share_path("models", "car.pt").read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="damaged"):
        load_checkpoint(truncated, load_system_config("car"))
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not a"):
        load_checkpoint(foreign, load_system_config("car"))
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt", load_system_config("car"))


def test_tampered_weights_are_refused(tmp_path):
    payload = torch.load(share_path("models", "car.pt"), weights_only=True)
    key = next(k for k in payload["state_dict"] if k.endswith("weight"))
    payload["state_dict"][key] = torch.zeros(3, 3)
    bad = tmp_path / "tampered.pt"
    torch.save(payload, bad)
    with pytest.raises(CheckpointError, match="mismatched weights"):
        load_checkpoint(bad, load_system_config("car"))


def test_training_learns(tmp_path, car_config):
    """One short epoch on a little data beats the untrained network by far (a real fit)."""
    data = dataset.generate(car_config, 2500, 5, progress=False)
    train_d, val_d = data.subset(slice(0, 2000)), data.subset(slice(2000, None))
    settings = training.TrainSettings(epochs=3, batch_size=512, threads=1)
    untrained = training.build_network(car_config, settings, train_d)
    before = training.evaluate(untrained, val_d, car_config)
    net, after = training.train(car_config, train_d, val_d, settings, progress=False)
    assert after["log_ratio_rmse"] < 0.2 * before["log_ratio_rmse"]
    for k in before["state_rmse"]:
        assert after["state_rmse"][k] < 0.5 * before["state_rmse"][k]


def test_model_info_cli(capsys):
    assert cli_main(["model-info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    for s in ("car", "hovercraft"):
        for a in ARCHITECTURES:
            m = info[f"{s}/{a}"]
            v = m["metadata"]["validation"]
            assert m["system"] == s and m["arch"] == a
            assert max(v["state_rmse_percent_of_range"].values()) < 1.0
            assert v["log_ratio_rmse"] < 0.03
            # the paper's 3x128 body; the all-steps networks are 3x256 (their calibrated
            # error bound is what an obstacle is inflated by)
            assert m["metadata"]["architecture"].startswith(
                "MLP 3x128" if a == "time" else "MLP 3x256")
            assert m["provenance"] == "shipped" and m["calibration_valid"]
            assert 0 < m["calibration_max_bound_m"] < 0.01


def test_cli_rejects_mismatched_checkpoint(capsys):
    code = cli_main(["model-info", "--system", "hovercraft", "--checkpoint",
                     str(share_path("models", "car.pt"))])
    assert code == 2
    assert "trained for system 'car'" in capsys.readouterr().err


def test_calibrate_cli_binds_the_bound_to_the_checkpoint(tmp_path, capsys):
    """calibrate writes a per-step bound that a later load accepts for that model only; the
    bound is what the network's position error stays under on fresh held-out draws."""
    from density_planner_ros.core.density.calibration import position_error
    from density_planner_ros.core.density.flow import ExactFlow, NetworkFlow
    out = tmp_path / "car_cal.pt"
    assert cli_main(["calibrate", "--system", "car", "--draws", "600", "--json",
                     "--out", str(out)]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["written"] and rec["draws"] == 600 and rec["coverage"] == 0.99
    assert len(rec["first_segment"]) == len(rec["chained_segments"]) == 50
    cfg = load_system_config("car")
    flow = NetworkFlow.from_checkpoint(cfg, out)
    assert flow.model.provenance == "foreign"
    bound = flow.margin(50)
    assert bound is not None and np.all(bound > 0)
    # fresh draws from the operating distribution: at most a few percent above the bound
    rng = np.random.default_rng(4321)
    half = 5 * np.asarray(cfg.initial_std)
    e0 = rng.uniform(-half, half, size=(3000, 3))
    d = rng.uniform(-1, 1, size=(3000, 2)) * np.asarray(cfg.disturbance_bounds)
    u = rng.uniform(cfg.control_low, cfg.control_high, size=(3000, 2))
    err = position_error(cfg, flow.push(e0, d, u, 50).e[1:].astype(float),
                         ExactFlow(cfg).push(e0, d, u, 50).e[1:])          # (50, n)
    assert np.mean(np.any(err > bound[0][:, None], axis=0)) < 0.05


def test_a_speed_floors_bound_covers_fresh_plans_at_or_above_it():
    """The calibration's bound for plans whose reference speed is at least a floor
    (``by_min_speed``) is the conformal quantile of those draws: on fresh first segments
    from that population each step's error stays under it at its coverage (99 %, at least
    97 % of 2,000 here), and a network flow gives it to a plan that fast."""
    from density_planner_ros.core.density.calibration import calibrate, position_error
    from density_planner_ros.core.density.flow import ExactFlow, NetworkFlow
    from density_planner_ros.core.density.margins import stored_margin
    cfg = load_system_config("car")
    flow = NetworkFlow.from_checkpoint(cfg, share_path("models", "car_trajectory.pt"))
    rec = calibrate(flow, cfg, draws=6000, seed=3)
    floors = {r["min_speed"]: r for r in rec["by_min_speed"]}
    assert set(floors) == {0.1, 0.3, 0.6}      # 1.0: fewer than 1,000 of 6,000 draws reach it
    assert [floors[f]["draws"] for f in (0.1, 0.3, 0.6)] == sorted(
        (floors[f]["draws"] for f in (0.1, 0.3, 0.6)), reverse=True)
    assert 0.25 < floors[0.6]["draws"] / 6000 < 0.45        # (0.7)^3 of the draws
    bound = np.asarray(floors[0.6]["first_segment"])
    rng = np.random.default_rng(77)
    half = 5 * np.asarray(cfg.initial_std)
    e0 = rng.uniform(-half, half, size=(2000, 3))
    d = rng.uniform(-1, 1, size=(2000, 2)) * np.asarray(cfg.disturbance_bounds)
    u = rng.uniform([0.6, cfg.control_low[1]], cfg.control_high, size=(2000, 2))
    err = position_error(cfg, flow.push(e0, d, u, 50).e[1:].astype(float),
                         ExactFlow(cfg).push(e0, d, u, 50).e[1:])          # (50, n)
    assert np.all(np.mean(err <= bound[:, None], axis=1) >= 0.97)
    meta = {"calibration": rec}
    np.testing.assert_array_equal(stored_margin(meta, 50, min_speed=0.8)[0], bound)
    np.testing.assert_array_equal(stored_margin(meta, 50, min_speed=0.05),
                                  stored_margin(meta, 50))


def test_a_plan_that_slows_down_keeps_the_tighter_bound_before_it_does(tmp_path):
    """Segment k's bound is that of the lowest reference speed of segments 0..k (its error
    depends on the controls up to it): a plan at 1.2 / 1.1 / 0.2 m/s inflates its first two
    segments by the 1 m/s floor's bounds and only the slow last one by the all-draws bound,
    and a check inflates each segment's obstacles by its own row."""
    from density_planner_ros.core.density.flow import NetworkFlow
    from density_planner_ros.core.density import network
    from density_planner_ros.core.risk.plan_geometry import PlanGeometry
    from density_planner_ros.core.world.scenario import build_scenario
    cfg = load_system_config("car")
    shipped = NetworkFlow.from_checkpoint(cfg, share_path("models", "car_trajectory.pt"))
    model = shipped.model
    cal = dict(model.metadata["calibration"])
    cal["by_min_speed"] = [{"min_speed": 1.0, "first_segment": [0.001] * 50,
                            "chained_segments": [0.0015] * 50}]
    path = network.save_checkpoint(tmp_path / "floors.pt", model.net, model.config,
                                   {**model.metadata, "calibration": cal})
    flow = NetworkFlow.from_checkpoint(cfg, path)
    everything = np.asarray(cal["chained_segments"][:50])
    slowing = np.array([[1.2, 0.0], [1.1, 0.1], [0.2, 0.0]])
    m = flow.margin(50, slowing)
    assert m.shape == (3, 50)
    np.testing.assert_array_equal(m[0], 0.001)
    np.testing.assert_array_equal(m[1], 0.0015)
    np.testing.assert_array_equal(m[2], everything)
    fast = flow.margin(50, slowing[:2])
    assert fast.shape == (2, 50) and fast[0, 0] == 0.001 and fast[1, 0] == 0.0015
    sc = build_scenario(cfg, [0.0, 0.0, 0.0], slowing.tolist(), 50,
                        [{"center": [1.0, 0.3], "radius": 0.1}])
    geo = PlanGeometry(sc, flow, m)
    np.testing.assert_allclose(geo.r[:, :, 0], 0.1 + m, rtol=1e-12)
