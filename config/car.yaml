# Kinematic car (paper, Appendix A): state (x, y, theta), controls (v, w).
# Tracking error (Kanayama, see docs/design.md): (e_x, e_y, e_theta).
system: car
dt: 0.02                 # s, forward Euler step
horizon: 50              # steps the network is trained for (1 s)
gains: {k1: 2.0, k2: 4.0, k3: 4.0}
control_low: [0.0, -1.0]   # reference control limits (v [m/s], w [rad/s])
control_high: [2.0, 1.0]
initial_std: [0.1, 0.1, 0.05]        # default error std (Gaussian)
disturbance_bounds: [0.05, 0.05]     # default |d_v| [m/s], |d_w| [rad/s] bounds (uniform)
# the Gaussian error is truncated at this many std per coordinate; the excluded tail
# mass (1.7e-6 car, 2.3e-6 hovercraft: below a tenth of the default threshold 1e-4)
# is reported and added to every upper bound
truncation_sigma: 5.0
training:
  error_box: [0.6, 0.6, 0.35]        # |e0| sampled uniformly inside this box
  disturbance_box: [0.1, 0.1]        # |d| sampled uniformly inside this box
  trajectories: 100000
  validation: 10000
