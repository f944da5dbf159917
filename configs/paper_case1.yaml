# The seed paper's case 1 (Merlet, section 5): no uncertainty, K = 1000 N/m on every cable.
# Run: cdpr-mc run configs/paper_case1.yaml --out results/paper_case1
name: paper_case1
description: CoGiRo (paper variant), circle, dt1 = 5 ms, dt2 = 1 ms, U = 0.1 s, no errors
robot: cogiro_paper            # configs/robots/cogiro_paper.yaml (mass 1/9.81 kg, K 1000 N/m)
trajectory:
  kind: circle
  centre: [0.0, 0.0, 2.0]      # m
  radius: 1.0                  # m
  # The paper states neither the speed nor the time law of its circle. One revolution in 60 s
  # with a rest-to-rest quintic time law is the reading that reproduces its case 1 best
  # (docs/reproduction.md; 10-30 s circles give errors 10-300 times larger).
  period: 60.0                 # s
  time_law: quintic
  revolutions: 1
controller:
  dt1: 0.005                   # s
  dt2: 0.001                   # s
  look_ahead: 2                # the high level aims at the pose of (k + 2) dt1
  # Section 5's inner loop, Vc + kp (Vc - Vm), with l0m and Vm measured every dt2: with
  # kp = 2 it reproduces case 1 within a factor 2.5 on every figure; the example's
  # Kp (l0c - l0m) law does not at any gain we tried (docs/reproduction.md).
  law: velocity
  measure_every: inner
  velocity_gain: 2.0
  time_constant: 0.1           # s, actuator U
  tau_min: 0.0                 # N
seed: 0
