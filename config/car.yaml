# Kinematic car (paper, Appendix A): state (x, y, theta), controls (v, w).
# Tracking error (Kanayama, see DESIGN.md): (e_x, e_y, e_theta).
system: car
dt: 0.02                 # s, forward Euler step
horizon: 50              # steps the network is trained for (1 s)
gains: {k1: 2.0, k2: 4.0, k3: 4.0}
control_low: [0.0, -1.0]   # reference control limits (v [m/s], w [rad/s])
control_high: [2.0, 1.0]
initial_std: [0.1, 0.1, 0.05]        # default error std (truncated at 3 sigma)
disturbance_bounds: [0.05, 0.05]     # default |d_v| [m/s], |d_w| [rad/s] bounds (uniform)
training:
  error_box: [0.5, 0.5, 0.3]         # |e0| sampled uniformly inside this box
  disturbance_box: [0.1, 0.1]        # |d| sampled uniformly inside this box
  trajectories: 50000
  validation: 10000
