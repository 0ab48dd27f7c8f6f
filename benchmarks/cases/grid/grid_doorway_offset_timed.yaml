description: The same doorway offset, timed by pose stamps at 0.4 m/s (the robot is slower at the jamb
  than the speed profile would be)
system: car
map: ../../../config/maps/office.yaml
footprint_radius: 0.15
path:
- [6.81, 6.8, 1.5708]
- [6.81, 7.9, 1.5708]
- [6.81, 9.0, 1.5708]
stamps: [0.0, 2.75, 5.5]
threshold: 0.0001
