# The paper's exact procedure (Appendix A, Algorithms 1-2): random start inside the hull, GA on
# Eq. 10, then two rounds of plain gradient descent (lr 0.001) on the piecewise Eq. 12 summed over
# H, anomaly cleaning between them. The paper gives no N_I, E_ga, C_m, C_c or E_gs: these are ours.
defaults:
  - default
  - _self_
init: random
calibrate: false
occupancy:
  enabled: false
outlier_std: 0.0
optimizer:
  name: ga
  polish: false
ga:
  population: 64
  generations: 200
gs:
  steps: 500
  lr: 0.001
  optimizer: sgd
  loss: piecewise
  # the paper sums over H (Σ); in our unit-RMS frame a sum with lr 0.001 diverges (measured: every
  # k cleaned to 0), and the paper does not say its frame, so the per-point mean is used
  reduction: mean
  rounds: 2
  schedule: constant
