# Monte Carlo of the paper's case 2: 10,000 samples, stiffness uniform +-5 % about the
# controller's 1000 N/m, the same measurement-error model. Long: hours on 2 CPU cores.
# Run: cdpr-mc run configs/paper_case2_mc.yaml --out results/paper_case2_mc
name: paper_case2_mc
description: case 2 over 10,000 samples of stiffness (+-5 %) and measurement error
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
    kind: uniform_pct           # K = 1000 (1 + U(-0.05, 0.05)) per cable and sample
    fraction: 0.05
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
montecarlo:
  samples: 10000
  seed: 0
  chunk_steps: 500
  trace_samples: [0, 1, 2]
  record_capacity: 1000
  band_stride: 10
flags: {near_slack_tension: 1.0e-3, near_slack_gap: 1.0e-6, condition: 1.0e8}
certification: {enabled: true, max_steps: 200, n_jobs: 2}
