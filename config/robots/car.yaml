# The paper's kinematic car (Appendix A) under Kanayama tracking: state (x, y, theta),
# controls (v, w), tracking error (e_x, e_y, e_theta) (docs/design.md). The schema of a
# robot file is docs/robots.md.
system: car                   # the robot's name: scenarios, messages and checkpoints carry it
kinematics: unicycle          # unicycle | hovercraft
controller: kanayama          # kanayama | pure_pursuit
gains: {k1: 2.0, k2: 4.0, k3: 4.0}   # the controller's parameters
dt: 0.02                      # s, forward Euler step
horizon: 50                   # steps the network is trained for (1 s)
control_low: [0.0, -1.0]      # reference control limits (v [m/s], w [rad/s])
control_high: [2.0, 1.0]
footprint_radius: 0.0         # m, against an occupancy grid (a scenario may give its own)
initial_model: truncated_gaussian
initial_std: [0.1, 0.1, 0.05]         # default error std
# the largest spread a check accepts: its 5-sigma support beyond the training box is
# followed on the closed-loop model instead of the network
max_initial_std: [0.3, 0.3, 0.15]
disturbance_model: uniform
disturbance_bounds: [0.05, 0.05]      # default |d_v| [m/s], |d_w| [rad/s] bounds
# the Gaussian error is truncated at this many std per coordinate; the excluded tail
# mass (1.7e-6 car, 2.3e-6 hovercraft: below a tenth of the default threshold 1e-4)
# is reported and added to every upper bound
truncation_sigma: 5.0
training:
  error_box: [0.6, 0.6, 0.35]        # |e0| sampled uniformly inside this box
  disturbance_box: [0.1, 0.1]        # |d| sampled uniformly inside this box
  trajectories: 100000
  validation: 10000
network:                              # checkpoints in models/, and their shapes
  trajectory: {checkpoint: car_trajectory.pt, hidden: 256, layers: 3, skip: bilinear}
  time: {checkpoint: car.pt, hidden: 128, layers: 3, skip: none}
