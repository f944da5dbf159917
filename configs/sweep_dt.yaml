# Sweep of the controller periods of case 2, dt1 and dt2 together (zip), ratio 5.
# Each point has other static settings, so each compiles its own program. 256 samples, 2 s.
# Run: cdpr-mc sweep configs/sweep_dt.yaml --out results/sweep_dt
name: sweep_dt
description: sensitivity of the errors to the control periods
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
  record_capacity: 200
certification: {enabled: false}
sweep:
  zip:
    controller.dt1: [0.0025, 0.005, 0.01, 0.02]
    controller.dt2: [0.0005, 0.001, 0.002, 0.004]
