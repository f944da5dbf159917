# The seed paper's case 2 (Merlet, section 5): real stiffness differs from the controller's
# K = 1000 N/m and the measured rest length has an error uniform in [-0.01, 0.1].
# Run: cdpr-mc run configs/paper_case2.yaml --out results/paper_case2
name: paper_case2
description: as case 1, with fixed real stiffness and a fresh uniform l0 measurement error
robot: cogiro_paper
trajectory:
  kind: circle
  centre: [0.0, 0.0, 2.0]
  radius: 1.0
  # Not stated in the paper: one revolution in 10 s, quintic (rest-to-rest) time law.
  period: 10.0
  time_law: quintic
  revolutions: 1
controller:
  dt1: 0.005
  dt2: 0.001
  look_ahead: 2
  law: proportional
  measure_every: outer
  time_constant: 0.1
  tau_min: 0.0
uncertainty:
  stiffness:
    kind: fixed
    values: [1050, 900, 950, 1020, 1010, 1000, 1040, 980]   # N/m, real K per cable
  stiffness_assumed: 1000.0                                # N/m, the controller's K
  measurement_error:
    distribution: uniform
    low: -0.01
    high: 0.1
    # The paper gives no unit for this range; "mm" is our default reading (see
    # docs/reproduction.md and cdpr_jax/_uncertainty.py for the cm / m alternatives).
    unit: mm
    mode: fresh                 # a new error at each measurement (the paper does not say)
    location: feedback          # the loop reads l0m = l0 + e
seed: 0
