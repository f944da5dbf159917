# NIST RoboCrane (Albus, Bostelman, Dagalakis 1992), 6 cables, suspended.
# Source: darwinlau/CASPR model files. Mass 1 kg (as in the source model).
# Cables run in pairs from three exit points to three platform points (A -> B).
# Stiffness and tension limits are not in the source: assumed 1e4 N/m, 0 to +inf N.
name: NIST RoboCrane
exit_points:
  - [-3.0, -1.7321, 3.0]
  - [-3.0, -1.7321, 3.0]
  - [ 3.0, -1.7321, 3.0]
  - [ 3.0, -1.7321, 3.0]
  - [ 0.0,  3.4642, 3.0]
  - [ 0.0,  3.4642, 3.0]
platform_points:
  - [ 0.0,  -0.866, 0.0]
  - [-0.75,  0.433, 0.0]
  - [ 0.0,  -0.866, 0.0]
  - [ 0.75,  0.433, 0.0]
  - [-0.75,  0.433, 0.0]
  - [ 0.75,  0.433, 0.0]
mass: 1.0
centre_of_mass: [0.0, 0.0, 0.0]
gravity: 9.81
stiffness: 1.0e4        # N/m, assumed
tension_min: 0.0
tension_max: .inf
