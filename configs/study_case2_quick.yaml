# The README's main command: case 2 as a Monte Carlo of 256 samples over the first 2 s,
# with certification of up to 50 flagged steps (a few minutes on 2 CPU cores).
# Run: cdpr-mc run configs/study_case2_quick.yaml --out results/quick && cdpr-mc report results/quick
name: study_case2_quick
description: case 2, 256 samples, 2 s, certification of up to 50 flagged steps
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
  duration: 2.0              # s (a short study)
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
  samples: 256
  seed: 0
  chunk_steps: 500
  trace_samples: [0]
  record_capacity: 1000
  band_stride: 10
certification: {enabled: true, max_steps: 50, n_jobs: 2}
