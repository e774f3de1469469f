# Validity map: the averaged model against the full one over eps and delta, for the paper's
# robot (physics.md section 5: R1 = 1.3, R2 = 0.7, alpha = 1, k = 0.2, a = 1, b = 0.4).
# Relative errors of the mean rotation rate and velocity, per forcing period at the period's
# mean heading, over 30 periods from heading 0.5 rad (docs/sweep.md, "Validity columns").
# Run from the repository root (under a minute on 2 cores):
#   bd-sweep docs/sweep_validity.yaml --out runs/sweep_validity
base: {dimensionless: {alpha: 1, R1: 1.3, R2: 0.7, k: 0.2, a: 1, b: 0.4, heading: 0.5}}
model: compare
vary:
  eps: {logspace: [0.005, 0.16, 16]}
  delta: {logspace: [0.001, 0.1, 13]}
duration: 188.49555921538757     # 30 forcing periods (the first 5 are the spring's warm-up)
plot:
  - {x: eps, y: delta, value: [rotation_rate_error, velocity_error]}
