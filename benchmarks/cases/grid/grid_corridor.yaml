description: 'Office map: east along the 2 m corridor 0.55 m above its lower wall (0.4 m clearance for
  the footprint) for 3.7 m, untimed; doorways of the rooms open below the route'
system: car
map: ../../../config/maps/office.yaml
footprint_radius: 0.15
path:
- [2.5, 8.55, 0.0]
- [5.0, 8.55, 0.0]
- [6.2, 8.55, 0.0]
threshold: 0.0001
