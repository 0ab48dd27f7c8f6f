"""Pictures like the paper's Fig. 3/4: the estimated density of the reachable states.

(a)-(d) the estimated density marginalised to the xy plane at four times, (e) the
density along the whole reference with the obstacles, (f) simulated true-system
trajectories beside it. The density is the learned one: samples of the initial
support pushed through the flow model, barycentric interpolation inside the hull
(:class:`BarycentricEstimator.hull_points`), mapped to world coordinates.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from density_planner_ros.analysis.figures import save_figure  # noqa: E402
from density_planner_ros.core.density.flow import FlowModel  # noqa: E402
from density_planner_ros.core.world.geometry import inside  # noqa: E402
from density_planner_ros.core.risk.ground_truth import sample_trajectories  # noqa: E402
from density_planner_ros.core.risk import BarycentricEstimator, propagate  # noqa: E402
from density_planner_ros.core.world.scenario import RiskScenario  # noqa: E402
from density_planner_ros.core.model.systems import TrackingSystem  # noqa: E402


def _obstacles(ax, scenario: RiskScenario) -> None:
    for o in scenario.obstacles:
        ax.add_patch(Circle(o.center[:2], o.radius, color="k", alpha=0.35, lw=0))


def render(scenario: RiskScenario, flow: FlowModel, out_dir: str | Path, *, samples: int = 2000,
           seed: int = 0, rollouts: int = 300, bins: int = 80) -> list[Path]:
    """Write density_xy.png ((a)-(d)) and density_trajectory.png ((e) beside (f)); return paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    system = TrackingSystem(scenario.config)
    est = BarycentricEstimator(samples=samples, seed=seed, hull_samples=20_000)
    rng = np.random.default_rng(seed)
    # steps of the whole plan: (t, world positions of hull points, weights)
    clouds: list[tuple[float, np.ndarray, np.ndarray]] = []
    for seg in propagate(scenario, flow, est.initial(scenario.uncertainty, rng),
                         drop_outside=True):
        first = 0 if seg.index == 0 else 1
        for k in range(first, seg.e.shape[0]):
            x, w = est.hull_points(seg.e[k], seg.log_rho[k], rng)
            t = (seg.index * scenario.steps_per_segment + k) * scenario.config.dt
            clouds.append((t, system.position_from_error(x, seg.q_ref[k])[:, :2], w))
    q_ref = system.reference_rollout(scenario.start, scenario.controls, scenario.steps_per_segment)
    paths = []

    # the paper's panels: t = 0, 0.3, 0.8 and 1.0 s (clipped to the plan)
    steps = np.round(np.array([0.0, 0.3, 0.8, 1.0]) / scenario.config.dt).astype(int)
    picks = np.unique(np.minimum(steps, len(clouds) - 1))
    fig, axes = plt.subplots(1, len(picks), figsize=(4 * len(picks), 3.6))
    for ax, i in zip(np.atleast_1d(axes), picks):
        t, pos, w = clouds[i]
        h, xe, ye = np.histogram2d(pos[:, 0], pos[:, 1], bins=bins, weights=w / w.sum())
        ax.imshow(h.T, origin="lower", extent=(xe[0], xe[-1], ye[0], ye[-1]), cmap="viridis",
                  aspect="equal")
        ax.set_title(f"t = {t:.2f} s")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    fig.suptitle("Estimated density of the reachable positions (marginal in xy)")
    fig.tight_layout()
    paths.append(save_figure(fig, out / "density_xy.png"))

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.8), sharex=True, sharey=True)
    for t, pos, w in clouds[::3]:
        sel = rng.choice(pos.shape[0], size=min(1500, pos.shape[0]), replace=False)
        c = np.log10(np.maximum(w[sel] / w.max(), 1e-6))
        ax1.scatter(pos[sel, 0], pos[sel, 1], c=c, s=1, cmap="viridis", vmin=-6, vmax=0)
    ax1.plot(q_ref[:, 0], q_ref[:, 1], "b-", lw=1, label="reference")
    _obstacles(ax1, scenario)
    ax1.set_title("(e) density along the reference (log10 relative)")
    traj = sample_trajectories(scenario, rollouts, seed)
    hit = inside(traj[1:, :, :scenario.config.position_dim], scenario.obstacles).any(axis=(0, 2))
    for j in range(traj.shape[1]):
        ax2.plot(traj[:, j, 0], traj[:, j, 1], color="r" if hit[j] else "g", lw=0.4, alpha=0.5)
    ax2.plot(q_ref[:, 0], q_ref[:, 1], "b-", lw=1)
    _obstacles(ax2, scenario)
    ax2.set_title(f"(f) {rollouts} simulated true-system trajectories ({int(hit.sum())} collide)")
    for ax in (ax1, ax2):
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    ax1.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    paths.append(save_figure(fig, out / "density_trajectory.png"))
    return paths
