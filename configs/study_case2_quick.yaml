# The README's main command: case 2 as a Monte Carlo of 2048 samples over the first 3 s (the span of the paper's figure 2), with certification of every flagged step.
# Run: cdpr-mc run configs/study_case2_quick.yaml --out results/case2-quick && cdpr-mc report results/case2-quick
name: study_case2_quick
description: "The README's main command: case 2 as a Monte Carlo of 2048 samples over the first 3 s (the span of the paper's figure 2), with certification of every flagged step."
robot: cogiro_paper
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
  duration: 3.0              # s
  # many slack/taut changes per run: locate them by interpolation in the batched engine
  # (the flagged periods are then verified rigorously by certify)
  locate_events: false
uncertainty:
  stiffness:
    kind: uniform_pct           # K = 1000 (1 + U(-0.1, 0.1)) per cable and sample: covers the
    fraction: 0.1               # paper's 900 .. 1050 N/m
  stiffness_assumed: 1000.0     # N/m, the controller's K
  measurement_error:
    distribution: uniform
    low: -0.01
    high: 0.1
    # The paper gives no unit for this range. "cm", drawn afresh at every measurement, between
    # encoder and cable (the loop tracks its encoder; the real rest length differs by e), is
    # the reading that reproduces its case-2 maxima and the slack/taut oscillation of its
    # figure 2 (docs/reproduction.md); "mm" is far too small, "m" moves the platform by 0.3 m.
    unit: cm
    mode: fresh
    location: encoder
montecarlo:
  samples: 2048
  seed: 0
  chunk_steps: 500
  trace_samples: [0, 1, 2]
  record_capacity: 1000
  band_stride: 10
flags: {near_slack_tension: 1.0e-3, near_slack_gap: 1.0e-6, condition: 1.0e8}
certification: {enabled: true, n_jobs: 2}  # every flagged step, beside the simulation
