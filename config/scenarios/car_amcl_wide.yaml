description: Car with an AMCL-like start spread (0.15 m, 0.15 m, 0.08 rad), wider than the network's training box holds at 5 sigma; an obstacle beside a straight-then-curving reference. The samples outside the box are followed on the closed loop.
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.0], [1.0, 0.2]]
steps_per_segment: 50
initial_std: [0.15, 0.15, 0.08]
obstacles:
  - {center: [0.8, -0.40], radius: 0.12}
threshold: 1.0e-4
