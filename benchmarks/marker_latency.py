"""Latency of the risk_estimator's check of a whole 8-segment plan, with and without its
risk_markers (target: <= 100 ms median with markers).

    OMP_NUM_THREADS=1 python benchmarks/marker_latency.py [--plans 40] [--system car]
        [--markers 150:5 300:10] [--out benchmarks/results]

The plans are those of test/reliability/test_load.py (the load test of
docs/fail_safe.md): 8 segments of 50 steps from the default world's start, speed 0.8-1.0 m/s,
turn rate +-0.05 rad/s, one fresh random plan per measurement (the estimator caches
pushed prefixes, so a plan is never checked twice). The node itself runs in this
process (its rclpy context on a private domain, localhost; nothing subscribes): the
default flow (all-steps network), importance estimator, 1,000 samples. In one run,
alternating plan by plan:

* **estimate only**: the node's check of a plan (its ``RiskChecker.check``: input checks
  and the estimator) -- what a ``estimate_risk`` call costs;
* **estimate + markers**, once per ``--markers`` setting (``marker_samples``:
  ``marker_stride``; the default compares the node's 150:5 with the earlier 300:10, which
  draw about as many points): everything the node does for a ``reference_trajectory``
  (``_on_reference``: the check, the RiskReport, risk_markers with the reachable set),
  with its parts timed inside it: the check, the report (build + publish), the reachable
  set (``marker_samples`` draws pushed through the flow) and the rest of the MarkerArray
  (obstacles, reference, CDR, publish).

Prints the medians (and quartiles) as a table and writes ``marker_latency.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402,F401  (OMP_NUM_THREADS=1 before numpy and torch)

import numpy as np  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plans", type=int, default=40, help="plans per column")
    ap.add_argument("--system", default="car", choices=("car", "hovercraft"))
    ap.add_argument("--markers", nargs="+", default=["150:5", "300:10"],
                    metavar="SAMPLES:STRIDE", help="marker_samples:marker_stride settings, "
                    "one column each (default: the node's default 150:5 and the earlier "
                    "300:10)")
    ap.add_argument("--domain-id", type=int, default=133)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    args = ap.parse_args(argv)
    settings = [tuple(int(v) for v in m.split(":")) for m in args.markers]

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy

    from dataclasses import replace

    from density_planner_ros.core.model.systems import TrackingSystem
    from density_planner_ros.core.world.demo_worlds import default_world_path, load_world
    from density_planner_ros.nodes import conversions as cv
    from density_planner_ros.nodes.risk_estimator import RiskEstimatorNode
    from density_planner_ros.nodes.views import MarkerSettings

    rclpy.init(args=["--ros-args", "-p", f"system:={args.system}",
                     "-p", "diagnostics_period:=0.0"], domain_id=args.domain_id)
    node = RiskEstimatorNode()
    labels = ["estimate only"] + [f"estimate + markers ({n} samples, stride {k})"
                                  for n, k in settings]
    cols: dict[str, list[float]] = {label: [] for label in labels}
    parts: dict[str, dict[str, list[float]]] = {
        label: {"check": [], "report": [], "reachable": [], "markers": []}
        for label in labels[1:]}
    try:
        if hasattr(node, "trigger_configure"):    # a managed node: configure loads the model
            node.trigger_configure()
            node.trigger_activate()
        config = node.config
        world = load_world(default_world_path(args.system), config)
        tracker = TrackingSystem(config)
        frame_id = node.params.check.frame_id
        node._on_scenario(cv.world_to_msg(world, node.get_clock().now().to_msg(), frame_id))
        current: dict[str, dict[str, list[float]]] = {}
        estimate = _instrument(node, current)
        rng = np.random.default_rng(0)
        valid = 0
        for k in range(len(labels) * (args.plans + 1)):      # the first round warms up
            u = np.column_stack([rng.uniform(0.8, 1.0, 8), rng.uniform(-0.05, 0.05, 8)])
            if config.control_dim == 3:
                u = np.column_stack([u[:, 0], np.zeros(8), u[:, 1]])
            states = tracker.reference_rollout(world.start, u, 50)
            msg = cv.trajectory_to_msg(config, states, u, 50, k + 1,
                                       node.get_clock().now().to_msg(), frame_id)
            column = k % len(labels)
            t0 = time.perf_counter()
            if column == 0:
                result = estimate(node._plan_input(msg))
                valid += bool(result.valid)
            else:
                node.params = replace(node.params, markers=MarkerSettings(*settings[column - 1]))
                current["parts"] = parts[labels[column]]
                node._on_reference(msg)
            dt = time.perf_counter() - t0
            if k >= len(labels):
                cols[labels[column]].append(dt)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    if valid < args.plans:
        raise SystemExit(f"only {valid} of {args.plans + 1} estimates were valid")

    def q(values: list[float]) -> tuple[float, float, float]:
        a = np.asarray(values) * 1e3
        return tuple(float(v) for v in np.percentile(a, [50, 25, 75]))

    names = {"check": "check (the estimate)", "report": "report (build + publish)",
             "reachable": "reachable set (push)", "markers": "marker array (CDR + publish)"}
    rows = [(labels[0], q(cols[labels[0]]))]
    for label in labels[1:]:
        p = parts[label]
        # per plan: the report's build + publish; the markers without the reachable set
        p["report"] = [a + b for a, b in zip(p["report"][::2], p["report"][1::2])]
        p["markers"] = [m - r for m, r in zip(p["markers"], p["reachable"])]
        rows.append((label, q(cols[label])))
        rows += [(f"  of which {names[key]}", q(v[1:])) for key, v in p.items()]   # [1:]: warm-up
    print(f"{args.system}, 8-segment plans, {args.plans} plans per column, one process, "
          f"the columns alternating plan by plan\n")
    print("| path | median | quartiles |\n|---|---|---|")
    for name, (med, lo, hi) in rows:
        print(f"| {name} | {med:.1f} ms | {lo:.1f} .. {hi:.1f} ms |")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "marker_latency.json").write_text(json.dumps({
        "system": args.system, "plans": args.plans, "markers": args.markers,
        "median_ms": {name: med for name, (med, _, _) in rows},
        "samples_ms": {label: [v * 1e3 for v in vals] for label, vals in cols.items()}},
        indent=1))
    return 0


def _instrument(node, current: dict[str, dict[str, list[float]]]):
    """Time the node's own steps inside ``_on_reference`` by wrapping its bound methods
    and the reachable set's function (into ``current["parts"]``, the column being
    measured); returns the unwrapped check (the estimate-only column calls it)."""
    from density_planner_ros.nodes import views
    original = node.checker.check

    def wrap(owner, name: str, key: str) -> None:
        fn = getattr(owner, name)

        def run(*a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                current["parts"][key].append(time.perf_counter() - t0)
        setattr(owner, name, run)
    wrap(node.checker, "check", "check")
    wrap(node, "_report", "report")
    wrap(node.pub_report, "publish", "report")
    wrap(views, "reachable_set", "reachable")
    wrap(node, "_markers", "markers")
    return original


if __name__ == "__main__":
    raise SystemExit(main())
