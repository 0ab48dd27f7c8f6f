description: 'Office map: the doorway 0.23 m right of its centre, untimed: a risk near the threshold'
system: car
map: ../../../config/maps/office.yaml
footprint_radius: 0.15
path:
- [6.78, 6.8, 1.5708]
- [6.78, 7.9, 1.5708]
- [6.78, 9.0, 1.5708]
threshold: 0.0001
