# The golden run: the README's main job's reading (case 2, cm errors drawn fresh at every
# measurement) on 8 samples x 0.2 s. Its stored results (tests/data/golden/) are what
# tests/test_golden.py compares against; regenerate them only for an intended change of results.
name: golden_case2
description: "Golden run: the main job's reading on 8 samples x 0.2 s."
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
  duration: 0.2              # s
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
  samples: 8
  seed: 0
  chunk_steps: 50
  trace_samples: [0]
  record_capacity: 400
  band_stride: 10
flags: {near_slack_tension: 1.0e-3, near_slack_gap: 1.0e-6, condition: 1.0e8}
certification: {enabled: true, n_jobs: 1, keep_certified: 0}
