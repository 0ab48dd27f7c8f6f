# The paper's hovercraft (Appendix B) under Kanayama tracking in the plane and a
# proportional climb: state (x, y, z, theta), controls (v, v_z, w), tracking error
# (e_x, e_y, e_z, e_theta) (docs/design.md). The schema of a robot file is docs/robots.md.
system: hovercraft
kinematics: hovercraft
controller: kanayama
gains: {k1: 2.0, k2: 4.0, k3: 4.0, k4: 2.0}
dt: 0.02
horizon: 50
control_low: [0.0, -1.0, -1.0]     # v [m/s], v_z [m/s], w [rad/s]
control_high: [2.0, 1.0, 1.0]
footprint_radius: 0.0
initial_model: truncated_gaussian
initial_std: [0.1, 0.1, 0.1, 0.05]
disturbance_model: uniform
disturbance_bounds: [0.05, 0.05, 0.05]   # |d_v|, |d_vz|, |d_w|
# the Gaussian error is truncated at this many std per coordinate; the excluded tail
# mass (1.7e-6 car, 2.3e-6 hovercraft: below a tenth of the default threshold 1e-4)
# is reported and added to every upper bound
truncation_sigma: 5.0
training:
  error_box: [0.6, 0.6, 0.6, 0.35]
  disturbance_box: [0.1, 0.1, 0.1]
  trajectories: 100000
  validation: 10000
network:
  trajectory: {checkpoint: hovercraft_trajectory.pt, hidden: 256, layers: 3, skip: bilinear}
  time: {checkpoint: hovercraft.pt, hidden: 128, layers: 3, skip: none}
