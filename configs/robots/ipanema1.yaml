# IPAnema 1 (Pott et al.), 8 cables, fully constrained.
# Source: darwinlau/CASPR model files: A = (+-2, +-1.5, 2) and (+-2, +-1.5, 0),
# B = (+-0.06, +-0.06, 0) with the same sign pattern; mass 25 kg; max force 720 N.
# Stiffness is not in the source: assumed 1e5 N/m.
name: IPAnema 1
exit_points:
  - [ 2.0,  1.5, 2.0]
  - [-2.0,  1.5, 2.0]
  - [-2.0, -1.5, 2.0]
  - [ 2.0, -1.5, 2.0]
  - [ 2.0,  1.5, 0.0]
  - [-2.0,  1.5, 0.0]
  - [-2.0, -1.5, 0.0]
  - [ 2.0, -1.5, 0.0]
platform_points:
  - [ 0.06,  0.06, 0.0]
  - [-0.06,  0.06, 0.0]
  - [-0.06, -0.06, 0.0]
  - [ 0.06, -0.06, 0.0]
  - [ 0.06,  0.06, 0.0]
  - [-0.06,  0.06, 0.0]
  - [-0.06, -0.06, 0.0]
  - [ 0.06, -0.06, 0.0]
mass: 25.0
centre_of_mass: [0.0, 0.0, 0.0]
gravity: 9.81
stiffness: 1.0e5        # N/m, assumed
tension_min: 0.0
tension_max: 720.0      # N
