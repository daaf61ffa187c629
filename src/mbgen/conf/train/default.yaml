steps: 3000
batch_size: 64
learning_rate: 1.0e-4
seed: ${seed}
