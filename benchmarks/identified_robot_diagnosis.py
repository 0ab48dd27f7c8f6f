"""Where an identified robot's risk estimate departs from its true system: the error split
into the identified dynamics' part and the identified uncertainty's part, on the cases of
benchmarks/identified_robot.py.

    python benchmarks/identified_robot_diagnosis.py ROBOT_FILE [--robot rpp_diffdrive]
        [--cases 0 1 ...] [--samples 200000] [--widen 1.6] [--seed 0]

For each case, importance-sampled Monte Carlo (a proposal with every standard deviation
widened by ``--widen`` inside the same support, weights the density ratio) of the Eq. 3
risk (the sum over steps of the probability of being inside the obstacle) under

* ``truth``: the true loop from the true uncertainty;
* ``dyn``: the identified loop from the *same* draws (its actuator state the actuators' own,
  as the true loop's), so only the identified dynamics differ;
* ``dyn+d``: as ``dyn`` with the identified noise model's disturbance (each true draw's d
  rescaled by the ratio of the bounds), so the dynamics and the noise scale differ;
* ``model``: the identified loop from the identified robot's own uncertainty (what its
  risk check estimates).

Ratios to ``truth`` tell which part misses. Per case also the sample-by-sample position
difference (identified minus true loop, same draws) at the obstacle's step along the
obstacle's normal: its median and its 99th percentile over the draws, and over the draws
the true loop takes past the obstacle's edge. And per disturbance axis the steady state
each loop settles to under a 3 sigma disturbance from a zero error (the late, rare events'
cause), as the offset along the normal at the case's step.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)
from scipy.special import ndtr, ndtri  # noqa: E402

from identified_robot import make_case  # noqa: E402
from density_planner_ros.core.model.config import load_robot  # noqa: E402
from density_planner_ros.core.model.systems import TrackingSystem  # noqa: E402
from density_planner_ros.core.model.uncertainty import (DISTURBANCE_CUT,  # noqa: E402
                                                        InitialUncertainty)
from density_planner_ros.core.risk.ground_truth import closed_loop_states_from  # noqa: E402
from density_planner_ros.core.world.scenario import build_scenario  # noqa: E402


def widened(unc: InitialUncertainty, n: int, widen: float, rng: np.random.Generator
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n draws (e0, d) of ``unc`` with every std widened, in the same support, and the log
    density ratio target / proposal of each (independent truncated normals)."""
    std = np.concatenate([np.asarray(unc.std), np.asarray(unc.disturbance_bounds) / DISTURBANCE_CUT])
    box = np.concatenate([unc.cut * np.asarray(unc.std), np.asarray(unc.disturbance_bounds)])
    q = widen * std
    lo, hi = ndtr(-box / q), ndtr(box / q)
    x = q * ndtri(rng.uniform(lo, hi, size=(n, std.size)))
    zt, zp = box / std, box / q
    logw = np.sum(-0.5 * (x / std) ** 2 + 0.5 * (x / q) ** 2 + np.log(q / std)
                  - np.log(ndtr(zt) - ndtr(-zt)) + np.log(ndtr(zp) - ndtr(-zp)), axis=1)
    de = len(unc.std)
    return x[:, :de], x[:, de:], logw


def rollout(cfg, start, controls, L, obstacle, e0, d, step: int, normal: np.ndarray,
            ref_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(steps inside the obstacle per draw, offset along the normal at ``step``)."""
    sc = build_scenario(cfg, start, controls.tolist(), L, obstacle)
    c = np.asarray(obstacle[0]["center"])
    r2 = obstacle[0]["radius"] ** 2
    inside = np.zeros(len(e0))
    offset = None
    for k, q in enumerate(closed_loop_states_from(sc, e0, d)):
        if k == 0:
            continue
        diff = q[:, :2] - c
        inside += np.einsum("nk,nk->n", diff, diff) < r2
        if k == step:
            offset = (q[:, :2] - ref_pos) @ normal
    return inside, offset


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("robot_file")
    ap.add_argument("--robot", default="rpp_diffdrive")
    ap.add_argument("--cases", type=int, nargs="+", default=list(range(8)))
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--widen", type=float, default=1.6)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    truth_cfg, ident_cfg = load_robot(args.robot), load_robot(args.robot_file)
    t_unc, i_unc = InitialUncertainty.from_config(truth_cfg), InitialUncertainty.from_config(ident_cfg)
    scale = np.asarray(ident_cfg.disturbance_bounds) / np.asarray(truth_cfg.disturbance_bounds)
    print("| case | step | truth | dyn/truth | dyn+d/truth | model/truth | diff median [mm] | "
          "diff p99 [mm] | diff past edge, median [mm] | steady d_v+ true/id [mm] | "
          "steady d_w+ true/id [mm] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for i in args.cases:
        start, controls, L, obstacle, step = make_case(truth_cfg, i)
        ref = TrackingSystem(truth_cfg).reference_rollout(start, controls, L)[step]
        normal = np.array([-math.sin(ref[2]), math.cos(ref[2])]) * (1 if i % 2 == 0 else -1)
        rng = np.random.default_rng(args.seed + 100 * i)
        e0, d, logw = widened(t_unc, args.samples, args.widen, rng)
        w = np.exp(logw)
        hit_t, off_t = rollout(truth_cfg, start, controls, L, obstacle, e0, d, step, normal, ref[:2])
        hit_i, off_i = rollout(ident_cfg, start, controls, L, obstacle, e0, d, step, normal, ref[:2])
        hit_s, _ = rollout(ident_cfg, start, controls, L, obstacle, e0, d * scale, step, normal,
                           ref[:2])
        e1, d1, logw1 = widened(i_unc, args.samples, args.widen, rng)
        hit_m, _ = rollout(ident_cfg, start, controls, L, obstacle, e1, d1, step, normal, ref[:2])
        truth = float(np.mean(w * hit_t))
        edge = np.linalg.norm(np.asarray(obstacle[0]["center"]) - ref[:2]) - obstacle[0]["radius"]
        diff = 1e3 * (off_i - off_t)
        past = off_t >= edge
        steady = []
        for j in range(2):
            dj = np.zeros((1, 2))
            dj[0, j] = truth_cfg.disturbance_bounds[j]
            z = np.zeros((1, len(t_unc.std)))
            _, o_t = rollout(truth_cfg, start, controls, L, obstacle, z, dj, step, normal, ref[:2])
            _, o_i = rollout(ident_cfg, start, controls, L, obstacle, z, dj, step, normal, ref[:2])
            steady.append(f"{1e3 * o_t[0]:.1f}/{1e3 * o_i[0]:.1f}")
        print(f"| {i} | {step} | {truth:.2e} | {np.mean(w * hit_i) / truth:.2f} | "
              f"{np.mean(w * hit_s) / truth:.2f} | {np.mean(np.exp(logw1) * hit_m) / truth:.2f} | "
              f"{np.median(diff):.2f} | {np.percentile(np.abs(diff), 99):.2f} | "
              f"{np.median(diff[past]) if past.any() else math.nan:.2f} | {steady[0]} | "
              f"{steady[1]} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
