chains: 2
seed: ${seed}
