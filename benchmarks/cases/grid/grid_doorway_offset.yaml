description: 'Office map: north through the 1.1 m doorway at x 6.0-7.1, 0.26 m right of its centre (a
  0.15 m footprint leaves 0.15 m to the jamb), untimed: the speed profile from rest; decided early, while
  the start-up uncertainty is wide'
system: car
map: ../../../config/maps/office.yaml
footprint_radius: 0.15
path:
- [6.81, 6.8, 1.5708]
- [6.81, 7.9, 1.5708]
- [6.81, 9.0, 1.5708]
threshold: 0.0001
