"""The ROS-free numerical core, one subpackage per concern.

* :mod:`.model` -- the systems' configuration, dynamics and Lyapunov controllers (one
  definition for numpy and CasADi), the uncertain initial condition, settings dataclasses;
* :mod:`.world` -- obstacles (discs, spheres, occupancy grids), risk scenarios, demo worlds;
* :mod:`.density` -- the learned flow map and density (Liouville), its data, training and
  calibration, and the exact closed loop behind the same interface;
* :mod:`.risk` -- collision risk from the density: estimators, bounds, ground truth;
* :mod:`.planning` -- the NLP reference planner, Algorithm 1, path references, grid paths;
* :mod:`.executive` -- the ROS-free executives the nodes adapt: the simulator session,
  the receding-horizon replanner, the path monitor, the grid navigator, and their events.

Applications built on it (the planning evaluation, bag evaluation, heatmaps) live in
:mod:`density_planner_ros.analysis`.
"""
