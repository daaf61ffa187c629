# Style-learner VAE (paper §2.2, §3.1); these are the paper's sizes.
# control points per avatar; the VAE input is d = 4 * n_control (160 for n = 40)
n_control: ${mbgen.n_control:${serializer.n},${serializer.n_max}}
# encoder hidden widths, input side first: 160 -> 1024 -> 512 -> 256 -> 128, then the mu / log-variance heads
encoder: [1024, 512, 256, 128]
# size of the latent z
latent: 128
# decoder hidden widths, latent side first (mirror of the encoder), then a linear layer back to d
decoder: [128, 256, 512, 1024]
# leaky ReLU slope for negative inputs
negative_slope: 0.01
