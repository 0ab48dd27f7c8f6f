description: Car, the paper's Fig. 5 case - a rare collision (truth about 5e-5 with the 5-sigma support) beside a straight-then-curved reference
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.0], [1.0, 0.3]]
steps_per_segment: 50
obstacles:
  - {center: [0.6, -0.40], radius: 0.1}
threshold: 1.0e-4
