# The seed paper's variant of CoGiRo (J-P. Merlet, "The influence of discrete-time control on
# the kinematico-static behavior of cable-driven parallel robot with elastic cables", sec. 5):
# the measured CoGiRo geometry (see cogiro.yaml for its source) with a platform of mass
# 1/9.81 kg (weight 1 N) and nylon-like cables of K = 1000 N/m, tau_min = 0. The paper does
# not state the centre of mass: the platform origin is used.
name: CoGiRo (paper variant)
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
mass: 0.10193679918450561   # kg = 1 / 9.81
centre_of_mass: [0.0, 0.0, 0.0]   # m, platform frame (not stated in the paper)
gravity: 9.81           # m/s^2
stiffness: 1000.0       # N/m, every cable (the paper: "roughly the stiffness of nylon")
tension_min: 0.0        # N
tension_max: .inf       # N
