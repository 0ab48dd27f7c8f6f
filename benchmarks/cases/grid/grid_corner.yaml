description: 'Office map: east along the corridor, a 0.6 m radius turn south into the doorway, cutting
  its left jamb by 2.6 cm (footprint 0.15 m), untimed: decided late, where the spread is set by the disturbances
  and a few millimetres of model error matter'
system: car
map: ../../../config/maps/office.yaml
footprint_radius: 0.15
path:
- [5.2, 9.0, 0.0]
- [5.576, 9.0, 0.0]
- [5.7313, 8.9796, 0.0]
- [5.876, 8.9196, 0.0]
- [6.0003, 8.8243, 0.0]
- [6.0956, 8.7, 0.0]
- [6.1556, 8.5553, 0.0]
- [6.176, 8.4, 0.0]
- [6.176, 6.8, -1.5708]
threshold: 0.0001
