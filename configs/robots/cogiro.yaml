# CoGiRo (LIRMM / Tecnalia), 8 cables, suspended: the measured "November 2015" geometry.
# Source: darwinlau/CASPR, data/model_config/models/SCDM/spatial_manipulators/CoGiRo/
#   CoGiRo_cables.xml, CoGiRo_bodies.xml and CoGiRo_description.pdf (Table I), citing
#   Gouttefarde et al., IEEE T-RO 31(2):501-510, 2015.
# Real platform: 91.058 kg, centre of mass (-0.034, -0.013, 0.264) m in the platform frame.
# Cables: 4 mm steel, section 8.2051e-6 m^2, Young's modulus 17-120 GPa (uncertain); max
# tension 5000 N.
# Stiffness: not a published number. K = E A / L with E = 60 GPa (inside the published
# range), A = 8.2051e-6 m^2 and L = 9.5 m (mean cable length at (0, 0, 2)) gives 5.18e4 N/m;
# this file uses 5.0e4 N/m for every cable. Override it for your study.
name: CoGiRo
exit_points:            # A_i, world frame, m
  - [-7.1775, -5.4361, 5.3911]
  - [-7.4594, -5.1504, 5.3999]
  - [-7.3911,  5.1940, 5.3976]
  - [-7.1026,  5.4753, 5.4094]
  - [ 7.2398,  5.3759, 5.4093]
  - [ 7.5208,  5.0851, 5.4200]
  - [ 7.4461, -5.2539, 5.3874]
  - [ 7.1608, -5.5342, 5.3973]
platform_points:        # b_i, platform frame, m
  - [ 0.5032, -0.4928,  0.0]
  - [-0.5097,  0.3508,  0.9976]
  - [-0.5032, -0.2700,  0.0]
  - [ 0.4960,  0.3561,  0.9996]
  - [-0.5032,  0.4928,  0.0]
  - [ 0.4998, -0.3404,  0.9991]
  - [ 0.5021,  0.2750, -0.0007]
  - [-0.5045, -0.3463,  0.9976]
mass: 91.058            # kg
centre_of_mass: [-0.034, -0.013, 0.264]   # m, platform frame
gravity: 9.81           # m/s^2
stiffness: 5.0e4        # N/m, every cable (see the header)
tension_min: 0.0        # N
tension_max: 5000.0     # N
