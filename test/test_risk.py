"""Collision-risk estimators against true-system Monte Carlo, and the `risk` CLI contract."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from density_planner_ros.core.density.flow import ExactFlow, NetworkFlow
from density_planner_ros.core.risk.ground_truth import ground_truth
from density_planner_ros.core.risk import (DEFAULT_ESTIMATOR, ESTIMATORS, SampleSet, make_estimator,
                                           propagate)
from density_planner_ros.core.world.scenario import scenario_from_dict

BASE = {"system": "car", "start": [0.0, 0.0, 0.0], "controls": [[1.0, 0.0], [1.0, 0.3]],
        "steps_per_segment": 50}


def car_scenario(center, radius, **kw):
    return scenario_from_dict({**BASE, "obstacles": [{"center": center, "radius": radius}], **kw})


@pytest.fixture(scope="module")
def mid_scenario():
    """A disc 0.24 m beside a straight-then-curved car reference, met at 0.6 s: truth about
    1.5e-3 (the initial error has contracted to about half by then)."""
    return car_scenario([0.6, -0.34], 0.1)


@pytest.fixture(scope="module")
def mid_truth(mid_scenario):
    return ground_truth(mid_scenario, 1_200_000, seed=5)  # standard error about 6%


def test_ground_truth_is_in_the_intended_range(mid_truth):
    assert 3e-4 < mid_truth.total_risk < 3e-3
    assert mid_truth.standard_error() < 0.15 * mid_truth.total_risk


def test_barycentric_with_exact_flow_within_factor_two(mid_scenario, mid_truth):
    est = make_estimator("barycentric", samples=1000, seed=3).estimate(mid_scenario,
                                                                      ExactFlow(mid_scenario.config))
    assert est.valid, est.reason
    ratio = est.total_risk / mid_truth.total_risk
    assert 0.5 <= ratio <= 2.0, ratio


def test_joint_barycentric_integrates_the_joint_density_the_error_hull_does_not():
    """Samples uniform on the polytope {0 <= e_x <= d_0 <= 1} x [0, 1]^3 (e_y, e_theta,
    d_1): the error marginal of e_x is 2 (1 - e_x), so P(e_x < 0.5) = 0.75 exactly. The
    joint (error, disturbance) hull is that polytope and its interpolated (constant)
    density gives 0.75; the error hull is the whole cube, which the per-sample densities
    fill uniformly, and gives its volume share 0.5: the paper's estimator errs where
    neighbours carry different disturbances."""
    import itertools

    from density_planner_ros.core.model.config import load_system_config
    from density_planner_ros.core.model.systems import TrackingSystem
    rng = np.random.default_rng(0)
    vertices = [[ex, ey, th, d0, d1] for ex, d0 in [(0.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
                for ey, th, d1 in itertools.product([0.0, 1.0], repeat=3)]
    inner = rng.uniform(size=(2000, 5))
    z = np.concatenate([np.array(vertices), inner[inner[:, 0] <= inner[:, 3]][:400]])
    z[:, 2] *= 1e-3            # a milliradian of heading error: positions barely rotate
    e, d = z[:, :3], z[:, 3:]
    system = TrackingSystem(load_system_config("car"))
    # a disc so large that it is the half-plane x > -0.5 here: position -e_x, so e_x < 0.5
    centers, radii = np.array([[999.5, 0.0]]), np.array([[1000.0]])
    got = {}
    for name in ("barycentric_joint", "barycentric"):
        est = make_estimator(name, samples=100, hull_samples=100_000)
        m, v = est.step_risk(e, d, np.zeros(len(z)), np.zeros(3), centers, radii, system,
                             np.random.default_rng(1))
        got[name] = (float(m[0]), math.sqrt(float(v[0])))
    assert abs(got["barycentric_joint"][0] - 0.75) < 5 * got["barycentric_joint"][1] + 2e-3
    assert abs(got["barycentric"][0] - 0.5) < 5 * got["barycentric"][1] + 2e-3


def test_joint_barycentric_on_the_true_loop_bounds_the_truth(mid_scenario, mid_truth):
    """On the exact closed loop the joint variant errs high at a small sample count (linear
    interpolation of a peaked density over coarse 5-d simplices), never low: its upper
    bound is above the truth."""
    est = make_estimator("barycentric_joint", samples=300, seed=3).estimate(
        mid_scenario, ExactFlow(mid_scenario.config))
    assert est.valid, est.reason
    assert est.total_risk_upper >= mid_truth.total_risk
    assert est.total_risk >= 0.5 * mid_truth.total_risk


@pytest.mark.parametrize("name, arch", [("barycentric", "time"), (DEFAULT_ESTIMATOR, "trajectory")])
def test_estimators_with_network_within_factor_two(mid_scenario, mid_truth, name, arch):
    flow = NetworkFlow.from_checkpoint(mid_scenario.config, arch=arch)
    est = make_estimator(name, samples=1000, seed=4).estimate(mid_scenario, flow)
    assert est.valid, est.reason
    assert 0.5 <= est.total_risk / mid_truth.total_risk <= 2.0


def test_importance_sampling_is_unbiased(mid_scenario, mid_truth):
    """Averaged over seeds, the adaptive importance sampler matches truth (exact flow)."""
    flow = ExactFlow(mid_scenario.config)
    vals = [make_estimator("importance", samples=1000, seed=s).estimate(mid_scenario, flow).total_risk
            for s in range(12)]
    assert np.mean(vals) == pytest.approx(mid_truth.total_risk, rel=0.25)
    assert max(vals) / min(vals) < 4


def test_importance_proposal_components_sample_their_density():
    """The importance weights divide by the proposal density: each component's sampler and
    density must agree (integral 1 over the unit cube, the same cell probabilities), a
    blend of components too."""
    from density_planner_ros.core.risk.proposals import (Blend, BoxMixture, Proposal,
                                                         TruncatedNormal)
    from density_planner_ros.core.model.uncertainty import InitialUncertainty
    rng = np.random.default_rng(7)
    tn = TruncatedNormal(np.array([0.95, 0.4, 0.1]), np.array([0.08, 0.5, 0.3]))
    boxes = BoxMixture(np.array([[0.1, 0.0, 0.5], [0.6, 0.2, 0.0]]),
                       np.array([[0.5, 0.3, 1.0], [1.0, 0.9, 0.4]]))
    # the whole mixture, with its defensive share of the initial distribution itself (a
    # 2-D error and one disturbance: a 3-D unit cube)
    unc = InitialUncertainty((0.1, 0.05), (0.0, 0.05))
    mix = Proposal(unc, [(0.7, tn), (0.3, boxes)], 0.1)

    class Drawn:                      # the mixture's sampler in the components' interface
        @staticmethod
        def place(pick, s):
            return mix.draw(s.shape[0], np.random.default_rng(11))

        pdf = staticmethod(mix.pdf)

    # a blend picks its part and hands the rest of ``pick`` on to a box mixture's own pick
    blend = Blend((0.25, tn), (0.75, boxes))
    for comp in (tn, boxes, blend, Drawn()):
        uniform = rng.uniform(size=(400_000, 3))
        assert comp.pdf(uniform).mean() == pytest.approx(1.0, abs=0.01)   # integral over cube
        pts = comp.place(rng.uniform(size=200_000), rng.uniform(size=(200_000, 3)))
        assert np.all((pts >= 0) & (pts <= 1))
        cell = np.all((pts >= [0.7, 0.2, 0.0]) & (pts <= [1.0, 0.6, 0.3]), axis=1).mean()
        inside = np.all((uniform >= [0.7, 0.2, 0.0]) & (uniform <= [1.0, 0.6, 0.3]), axis=1)
        expected = (comp.pdf(uniform) * inside).mean()   # = integral of pdf over the cell
        assert cell == pytest.approx(expected, rel=0.03, abs=2e-3)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_unreachable_obstacle_has_exactly_zero_risk(name):
    """5 sigma of 0.1 m at the start, contracted by the time the disc is passed: an
    obstacle 0.9 m beside the path is unreachable."""
    sc = car_scenario([1.0, -0.9], 0.1)
    truth = ground_truth(sc, 100_000, seed=1)
    assert truth.total_risk == 0.0
    est = make_estimator(name, samples=500, seed=0).estimate(sc, ExactFlow(sc.config))
    assert est.valid and est.total_risk == 0.0 and est.safe
    # nothing to add but the tail beyond the support (the reach baseline ignores it)
    assert est.total_risk_upper == (0.0 if name == "reach" else est.excluded_mass)


def test_risk_grows_with_radius():
    flow = None
    risks = []
    for r in (0.06, 0.1, 0.14):
        sc = car_scenario([0.6, -0.32], r)
        flow = flow or NetworkFlow.from_checkpoint(sc.config)
        risks.append(make_estimator(DEFAULT_ESTIMATOR, samples=1000, seed=0).estimate(sc, flow).total_risk)
    assert risks[0] < risks[1] < risks[2]


def test_per_step_and_segment_sums(mid_scenario):
    est = make_estimator("nearest", samples=800, seed=0).estimate(mid_scenario,
                                                                  ExactFlow(mid_scenario.config))
    assert len(est.segments) == 2
    for seg in est.segments:
        assert seg.per_step.shape == (50,)
        assert seg.risk == pytest.approx(seg.per_step.sum())
        # a segment is certified when the bound of its prefix is below the threshold
        assert seg.safe == (seg.prefix_upper <= est.threshold)
        assert seg.risk_upper >= seg.risk and seg.std_error >= 0
    assert est.segments[1].prefix_upper >= est.segments[0].prefix_upper
    assert est.total_risk == pytest.approx(sum(s.risk for s in est.segments))
    assert est.total_risk_upper == est.segments[-1].prefix_upper


@pytest.mark.parametrize("flow", ["network", "exact"])
def test_propagate_at_selected_steps_matches_the_full_push(mid_scenario, flow):
    """The cheap chained path (a few steps per segment, for the importance estimator)
    gives the same errors as the full push, including across the segment boundary."""
    cfg = mid_scenario.config
    fl = NetworkFlow.from_checkpoint(cfg) if flow == "network" else ExactFlow(cfg)
    rng = np.random.default_rng(3)
    e0, d = mid_scenario.uncertainty.sample(500, rng)
    start = SampleSet(e0, d, np.zeros(500))
    full = list(propagate(mid_scenario, fl, start))
    part = list(propagate(mid_scenario, fl, start, at=[np.array([3, 20]), np.array([1, 49])]))
    for f, p, want in zip(full, part, ([3, 20, 50], [1, 49, 50])):
        assert p.steps.tolist() == want and p.log_rho is None
        np.testing.assert_allclose(p.e, f.e[want], atol=1e-5)
        np.testing.assert_allclose(p.q_ref, f.q_ref[want])


def test_out_of_domain_uncertainty_is_invalid_never_safe():
    """Errors beyond the network's training box cannot be estimated: invalid and unsafe."""
    sc = car_scenario([5.0, 5.0], 0.1, initial_std=[0.5, 0.5, 0.2])
    est = make_estimator("barycentric", samples=200).estimate(sc, NetworkFlow.from_checkpoint(sc.config))
    assert not est.valid and not est.safe
    assert "training box" in est.reason
    assert math.isinf(est.total_risk)


# ------------------------------------------------------------------ CLI contract
def _run(args, tmp_path=None):
    return subprocess.run([sys.executable, "-m", "density_planner_ros.cli", *args],
                          capture_output=True, text=True, timeout=300)


def _write(tmp_path, data, name="s.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return str(p)


def test_risk_cli_contract(tmp_path):
    # one segment (the disc is beside its first metre): the contract, not the estimate
    f = _write(tmp_path, {**BASE, "controls": BASE["controls"][:1],
                          "obstacles": [{"center": [0.6, -0.32], "radius": 0.1}],
                          "initial_std": [0.1, 0.1, 0.05], "disturbance_bounds": [0.05, 0.05]})
    res = _run(["risk", "--scenario", f, "--estimator", "nearest", "--samples", "500",
                "--seed", "1", "--repeat", "2", "--json"])
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    for key, typ in [("total_risk", float), ("safe", bool), ("threshold", float),
                     ("estimator", str), ("samples", int), ("segments", list),
                     ("compute_time_s", float), ("system_params", dict),
                     ("total_risk_upper", float), ("std_error", float),
                     ("collision_probability_upper", float), ("confidence", float),
                     ("model_margin", float), ("excluded_mass", float)]:
        assert isinstance(out[key], typ), key
    # an interpolation estimator follows no trajectories: the touch probability is only
    # bounded (by the Eq. 3 risk)
    assert out["collision_probability"] is None
    assert out["collision_probability_upper"] == pytest.approx(min(1.0, out["total_risk_upper"]))
    assert out["total_risk_upper"] >= out["total_risk"] + out["excluded_mass"]
    assert out["estimator"] == "nearest" and out["samples"] == 500
    assert len(out["compute_times_s"]) == 2
    assert out["compute_time_s"] == pytest.approx(float(np.median(out["compute_times_s"])))
    seg = out["segments"][0]
    assert set(seg) >= {"index", "risk", "per_step", "safe", "risk_upper",
                        "collision_probability"} and len(seg["per_step"]) == 50
    sp = out["system_params"]
    assert sp["dt"] == 0.02 and set(sp["gains"]) == {"k1", "k2", "k3"}
    assert sp["initial_std"] == [0.1, 0.1, 0.05] and sp["disturbance_bounds"] == [0.05, 0.05]
    assert sp["truncation_sigma"] == 5.0
    assert out["safe"] == (out["total_risk_upper"] <= out["threshold"])


def test_risk_cli_default_estimator_reports_touch_probability(tmp_path):
    f = _write(tmp_path, {**BASE, "obstacles": [{"center": [0.6, -0.32], "radius": 0.1}]})
    res = _run(["risk", "--scenario", f, "--flow", "exact", "--json"])
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["estimator"] == "importance" and out["model_margin"] == 0.0
    assert 0 < out["collision_probability"] <= out["total_risk"]
    assert out["collision_probability"] <= out["collision_probability_upper"] <= 1.0
    assert all(0 <= s["collision_probability"] <= s["risk"] for s in out["segments"])
    assert not out["safe"]


def test_risk_cli_reports_the_resimulated_samples(tmp_path):
    """On the network the samples inside an inflated obstacle are re-simulated (counted in
    ``resimulated``); --no-resimulate keeps the network's own counts and the same draws'
    bound never falls below the estimate either way."""
    f = _write(tmp_path, {**BASE, "obstacles": [{"center": [0.6, -0.32], "radius": 0.1}]})
    outs = []
    for extra in ([], ["--no-resimulate"]):
        res = _run(["risk", "--scenario", f, "--json", *extra])
        assert res.returncode == 0, res.stderr
        outs.append(json.loads(res.stdout))
    on, off = outs
    assert on["resimulated"] > 0 and off["resimulated"] == 0
    assert on["total_risk"] != off["total_risk"]
    assert all(o["total_risk"] <= o["total_risk_upper"] for o in outs)


def test_ground_truth_cli_same_shape(tmp_path):
    f = _write(tmp_path, {**BASE, "obstacles": [{"center": [0.6, -0.32], "radius": 0.1}]})
    res = _run(["ground-truth", "--scenario", f, "-n", "20000", "--json", "--quiet"])
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["estimator"] == "ground_truth" and out["samples"] == 20000
    assert {"total_risk", "safe", "threshold", "segments", "system_params", "total_risk_upper",
            "std_error", "collision_probability", "collision_probability_upper"} <= set(out)
    assert {"risk_upper", "collision_probability"} <= set(out["segments"][0])
    assert out["collision_probability"] <= out["collision_probability_upper"]


@pytest.mark.parametrize("patch, needle", [
    ({"system": "boat"}, "unknown system"),
    ({"start": [0.0, 0.0]}, "start must have 3"),
    ({"controls": [[1.0, 0.0, 0.0]]}, "controls[0] must have 2"),
    ({"start": [0.0, float("nan"), 0.0]}, "finite"),
    ({"obstacles": [{"center": [1.0, 0.0], "radius": -0.1}]}, "radius"),
    ({"obstacles": [{"center": [1.0, 0.0, 0.0], "radius": 0.1}]}, "needs 2"),
    ({"steps_per_segment": 80}, "horizon"),
    ({"steps_per_segment": 0}, "steps_per_segment"),
    ({"controls": []}, "at least one segment"),
    ({"colour": "red"}, "unknown scenario keys"),
    # a boolean is not a number (radius: true was once a radius of 1 m)
    ({"obstacles": [{"center": [1.0, 0.0], "radius": True}]}, "obstacle radius must be a number"),
    ({"obstacles": [{"center": [True, 0.0], "radius": 0.1}]}, "obstacle centre must be a list"),
    ({"goal_tolerance": True}, "goal_tolerance"),
    ({"goal": [True, 0.0]}, "goal entries must be numbers"),
    ({"obstacles": [{"center": [1.0, 0.0], "radius": 10**400}]}, "finite"),
])
def test_risk_cli_rejects_bad_scenarios(tmp_path, patch, needle):
    res = _run(["risk", "--scenario", _write(tmp_path, {**BASE, **patch}), "--json"])
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert res.stdout == ""


_GOOD_TEXT = yaml.safe_dump({**BASE, "obstacles": [{"center": [0.6, -0.32], "radius": 0.1}]})


@pytest.mark.parametrize("content, args, needle", [
    (_GOOD_TEXT.encode() + b"description: caf\xe9\n", [], "is not UTF-8 text"),
    ((_GOOD_TEXT + "description: " + "[" * 20_000 + "]" * 20_000 + "\n").encode(), [],
     "nested too deeply"),
    ((_GOOD_TEXT + "1: a\nb: c\n").encode(), [], "unknown scenario keys: ['b', 1]"),
    ((_GOOD_TEXT + "description: [\n").encode(), [], "is not valid YAML"),
    (_GOOD_TEXT.replace("steps_per_segment: 50", "steps_per_segment: " + "9" * 5000).encode(),
     [], "holds a value YAML cannot read"),
    (b"- 1\n- 2\n", [], "must be a YAML mapping"),
    (_GOOD_TEXT.encode(), ["--samples", "10000000000"], "--samples must be in 10..10_000_000"),
], ids=["not UTF-8", "nested 20000 deep", "int and str unknown keys", "broken YAML",
        "5000-digit integer", "a list", "10^10 samples"])
def test_risk_cli_refuses_unreadable_scenario_files_with_one_line(tmp_path, content, args,
                                                                   needle):
    """Each of these was once a traceback (UnicodeDecodeError, RecursionError,
    TypeError from sorting the unknown keys, ValueError) or ran 10^10 samples."""
    path = tmp_path / "s.yaml"
    path.write_bytes(content)
    res = _run(["risk", "--scenario", str(path), "--json", *args])
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert res.stdout == ""


def test_heatmap_cli_writes_the_figures(tmp_path):
    import matplotlib.image as mpimg
    f = _write(tmp_path, {**BASE, "obstacles": [{"center": [0.6, -0.31], "radius": 0.1}]})
    res = _run(["heatmap", "--scenario", f, "--out", str(tmp_path / "fig"), "--samples", "400"])
    assert res.returncode == 0, res.stderr
    for name in ("density_xy.png", "density_trajectory.png"):
        img = mpimg.imread(tmp_path / "fig" / name)
        assert img.shape[0] > 200 and img.shape[1] > 600
        assert float(img[..., :3].std()) > 0.05  # not a blank canvas
