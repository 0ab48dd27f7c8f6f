description: 'Office map: 2 m across the middle of the lower-left room, walls and desks more than 1 m
  away: probability exactly 0'
system: car
map: ../../../config/maps/office.yaml
footprint_radius: 0.15
path:
- [1.5, 5.5, 0.0]
- [3.5, 5.5, 0.0]
threshold: 0.0001
