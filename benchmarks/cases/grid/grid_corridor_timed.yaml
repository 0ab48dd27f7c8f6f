description: The same corridor route timed by pose stamps at 0.6 m/s
system: car
map: ../../../config/maps/office.yaml
footprint_radius: 0.15
path:
- [2.5, 8.55, 0.0]
- [5.0, 8.55, 0.0]
- [6.2, 8.55, 0.0]
stamps: [0.0, 4.1667, 6.1667]
threshold: 0.0001
