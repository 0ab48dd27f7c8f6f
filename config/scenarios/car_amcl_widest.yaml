description: Car with the widest start spread it supports (0.3 m, 0.3 m, 0.15 rad, max_initial_std), most of its 5-sigma support outside the network's training box; an obstacle beside a straight-then-curving reference. The samples outside the box are followed on the closed loop.
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.0], [1.0, 0.2]]
steps_per_segment: 50
initial_std: [0.3, 0.3, 0.15]
obstacles:
  - {center: [0.9, -0.8], radius: 0.15}
threshold: 1.0e-4
