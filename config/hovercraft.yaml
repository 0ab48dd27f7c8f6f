# Hovercraft (paper, Appendix B): state (x, y, z, theta), controls (v, v_z, w).
# Tracking error (Kanayama in xy, see DESIGN.md): (e_x, e_y, e_z, e_theta).
system: hovercraft
dt: 0.02
horizon: 50
gains: {k1: 2.0, k2: 4.0, k3: 4.0, k4: 2.0}
control_low: [0.0, -1.0, -1.0]     # v [m/s], v_z [m/s], w [rad/s]
control_high: [2.0, 1.0, 1.0]
initial_std: [0.1, 0.1, 0.1, 0.05]
disturbance_bounds: [0.05, 0.05, 0.05]   # |d_v|, |d_vz|, |d_w|
training:
  error_box: [0.5, 0.5, 0.5, 0.3]
  disturbance_box: [0.1, 0.1, 0.1]
  trajectories: 50000
  validation: 10000
