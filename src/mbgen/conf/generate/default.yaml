count: 1000
seed: ${seed}
