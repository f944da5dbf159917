# IPAnema 3 (Fraunhofer IPA), 8 cables, fully constrained, crossed.
# Source: cable-robots/cdpyr, src/cdpyr/robot/sample.py, ipanema_3(). Mass 30 kg,
# inertia diag(5.226154, 0.637352, 4.723802) kg m^2 (not used by the statics).
# Row i pairs the source's exit point with the platform point it is cabled to
# (A1-B5, A2-B6, A3-B7, A4-B8, A5-B1, A6-B2, A7-B3, A8-B4).
# Stiffness and tension limits are not in the source: the values below are assumptions
# (synthetic-fibre cables of about 1e5 N/m, tensions 0-3000 N); override them for a study.
name: IPAnema 3
exit_points:
  - [-8.544,  5.463,  3.202]
  - [ 8.184,  5.692,  3.236]
  - [ 8.224, -5.492,  3.250]
  - [-8.491, -5.322,  3.221]
  - [-8.192,  5.648, -0.589]
  - [ 7.208,  6.463, -0.548]
  - [ 7.869, -5.557, -0.527]
  - [-8.270, -5.545, -0.582]
platform_points:
  - [-0.070,  0.648, -0.260]
  - [ 0.060,  0.648, -0.262]
  - [ 0.060, -0.651, -0.262]
  - [-0.070, -0.651, -0.260]
  - [-0.085,  0.748,  0.261]
  - [ 0.095,  0.749,  0.260]
  - [ 0.095, -0.745,  0.260]
  - [-0.085, -0.746,  0.261]
mass: 30.0
centre_of_mass: [0.0, 0.0, 0.0]
gravity: 9.81
stiffness: 1.0e5        # N/m, assumed (see the header)
tension_min: 0.0
tension_max: 3000.0     # N, assumed
