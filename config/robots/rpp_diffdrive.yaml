# A differential-drive robot under a Nav2-like regulated pure pursuit with a first-order
# actuator lag (docs/robots.md): not one of the paper's robots. It ships no network: its
# checks run on the exact closed loop (flow exact) until one is trained for it
# (density-planner train --robot rpp_diffdrive).
system: rpp_diffdrive
kinematics: unicycle
controller: pure_pursuit
gains: {lookahead_time: 0.6, min_lookahead: 0.3, max_lookahead: 0.9, speed_gain: 1.0,
        min_turn_radius: 0.4, actuator_lag: 0.1}
dt: 0.02
horizon: 50
control_low: [0.0, -1.0]
control_high: [2.0, 1.0]
footprint_radius: 0.0
initial_model: truncated_gaussian
initial_std: [0.1, 0.1, 0.05, 0.02, 0.02]   # e_x, e_y, e_theta, e_v, e_w
max_initial_std: [0.3, 0.3, 0.15, 0.05, 0.05]
disturbance_model: truncated_gaussian   # N(0, (bound / 3)^2) cut at +-bound
disturbance_bounds: [0.08, 0.08]
truncation_sigma: 5.0
training:
  error_box: [0.6, 0.6, 0.35, 0.3, 0.3]
  disturbance_box: [0.16, 0.16]
  trajectories: 100000
  validation: 10000
