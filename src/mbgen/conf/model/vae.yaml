# Style-learner VAE (paper §2.2, §3.1)
n_control: ${serializer.n}
encoder: [1024, 512, 256, 128]
latent: 128
decoder: [128, 256, 512, 1024]
negative_slope: 0.01
