description: The same corner timed by pose stamps at 0.45 m/s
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
stamps: [0.0, 0.8356, 1.1836, 1.5317, 1.8798, 2.2278, 2.5759, 2.924, 6.4795]
threshold: 0.0001
