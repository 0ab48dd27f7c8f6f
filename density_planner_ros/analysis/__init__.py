"""Applications on the core: the planning evaluation (paper Fig. 8), the offline
evaluation of recorded bags, density heatmaps (Fig. 3/4) and the benchmarks' shared
helpers. Nothing in :mod:`density_planner_ros.core` imports from here."""
