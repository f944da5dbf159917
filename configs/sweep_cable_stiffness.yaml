# When does discrete-time control stop prohibiting tension control? Sweep of the nominal
# cable stiffness K (N/m, every cable, log-spaced 1e3 .. 1e5) with the +-5 % spread and the
# measurement error of case 2: stiffer cables turn the same l0 error into larger tension
# errors and more slack/taut changes. 256 samples, 2 s per point. Base: the P law of the
# paper's example on a 10 s circle with the mm reading of the l0 error in the feedback path
# (a noisy sensor, no cable motion), the set-up of the answer in docs/findings.md.
# Run: cdpr-mc sweep configs/sweep_cable_stiffness.yaml --out results/sweep_k
name: sweep_cable_stiffness
description: tension control against cable stiffness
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
  locate_events: false       # configuration changes by interpolation (certify checks them)
uncertainty:
  stiffness:
    kind: uniform_pct           # K = 1000 (1 + U(-0.05, 0.05)) per cable and sample
    fraction: 0.05
  measurement_error:
    distribution: uniform
    low: -0.01
    high: 0.1
    # The paper gives no unit for this range; "mm" is our default reading (see
    # docs/reproduction.md and cdpr_jax/uncertainty/models.py for the cm / m alternatives).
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
  grid:
    robot.stiffness: [1000.0, 3162.3, 10000.0, 31622.8, 100000.0]
