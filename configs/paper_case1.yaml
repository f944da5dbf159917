# The seed paper's case 1 (Merlet, section 5): no uncertainty, K = 1000 N/m on every cable.
# Run: cdpr-mc run configs/paper_case1.yaml --out results/paper_case1
name: paper_case1
description: CoGiRo (paper variant), circle, dt1 = 5 ms, dt2 = 1 ms, U = 0.1 s, no errors
robot: cogiro_paper            # configs/robots/cogiro_paper.yaml (mass 1/9.81 kg, K 1000 N/m)
trajectory:
  kind: circle
  centre: [0.0, 0.0, 2.0]      # m
  radius: 1.0                  # m
  # The paper states neither the speed nor the time law of its circle: our choice is one
  # revolution in 10 s with a rest-to-rest quintic time law (docs/reproduction.md).
  period: 10.0                 # s
  time_law: quintic
  revolutions: 1
controller:
  dt1: 0.005                   # s, high-level period
  dt2: 0.001                   # s, inner period
  look_ahead: 2                # the high level aims at (k + 2) dt1
  law: proportional            # Kp (l0c - l0m); Kp not stated in the paper: default 1/(2 dt1)
  measure_every: outer         # l0m measured at k dt1
  time_constant: 0.1           # s, actuator U
  tau_min: 0.0                 # N
uncertainty:
  stiffness: {kind: nominal}
  measurement_error: {distribution: none}
