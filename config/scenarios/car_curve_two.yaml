description: Car, left curve then straight, one obstacle inside the curve early, one outside the curve in segment 1 (reached only through the disturbances)
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.4], [1.0, 0.4], [1.2, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.2563, 0.3742], radius: 0.08}
  - {center: [1.5376, 0.2494], radius: 0.15}
threshold: 1.0e-4
