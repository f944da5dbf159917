# Robust tuning of the paper's case 2 (the README's quick study: CoGiRo's paper variant, real
# stiffness 1000 N/m +- 10 %, the fresh l0 error U[-0.01, 0.1] cm between encoder and cable):
# the inner loop's velocity gain, the tension level tau_min and the controller's assumed
# stiffness against the mean over the samples of the maximum tension deviation (% of the
# optimal tension), with the 95 % quantile of the maximum positioning error kept under 1.5 mm. The result is in docs/findings.md.
# Run: cdpr-mc tune configs/tune_case2.yaml --out results/tune-case2 && cdpr-mc report results/tune-case2
name: tune_case2
description: "Case 2: the velocity gain, tau_min and the assumed stiffness tuned against the mean maximum tension deviation (%), held-out comparison and sensitivity."
robot: cogiro_paper
trajectory:
  kind: circle
  centre: [0.0, 0.0, 2.0]      # m
  radius: 1.0                  # m
  period: 60.0                 # s, one revolution with a quintic time law (docs/reproduction.md)
  time_law: quintic
  revolutions: 1
controller:
  dt1: 0.005                   # s
  dt2: 0.001                   # s
  look_ahead: 2
  law: velocity                # Vc + kp (Vc - Vm), l0m and Vm measured every dt2
  measure_every: inner
  velocity_gain: 2.0           # kp of the paper's reproduction: the start of the tuning
  time_constant: 0.1           # s, actuator U
  tau_min: 0.0                 # N
  duration: 1.0                # s
  locate_events: false
uncertainty:
  stiffness:
    kind: uniform_pct          # K = 1000 (1 + U(-0.1, 0.1)) per cable and sample
    fraction: 0.1
  stiffness_assumed: 1000.0    # N/m, the controller's K (a decision variable below)
  stiffness_nominal: 1000.0    # N/m, the real cables' nominal
  measurement_error:
    distribution: uniform
    low: -0.01
    high: 0.1
    unit: cm                   # the reading that reproduces the paper (docs/reproduction.md)
    mode: fresh
    location: encoder
montecarlo:                    # engine options of the held-out runs
  samples: 512
  seed: 0
  chunk_steps: 500
  band_stride: 10
tune:
  samples: 128                 # training samples, the same at every iteration
  seed: 0
  variables:
    velocity_gain: {lower: 0.25, upper: 16.0, scale: log}
    # the minimum-norm tensions on this trajectory lie in [0.36, 0.44] N, and the tension
    # distribution is feasible up to about 0.39 N: tau_min acts only in between
    tau_min: {lower: 0.0, upper: 0.38}
    # the controller's K (the real cables keep their nominal 1000 N/m): a lower K commands
    # more elongation, against the error's mean of 0.45 mm that lengthens the real cables
    stiffness_assumed: {lower: 300.0, upper: 1500.0, scale: log}
  objective:
    figure: max_tension_deviation_pct
    risk: mean
    temperature: 1.0           # %, of the log-sum-exp that smooths the maximum
  constraints:
    - figure: max_position_error_m
      risk: quantile
      level: 0.95
      limit: 1.5e-3            # m
      weight: 100.0
      temperature: 1.0e-5      # m
  optimiser: {name: adam, learning_rate: 0.08, steps: 30, patience: 8, tolerance: 1.0e-4}
  heldout: {samples: 512, seed: 1}
  sensitivity: {enabled: true, samples: 64, sobol_base: 64, seed: 2}
