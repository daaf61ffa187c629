"""The style-learner: a VAE over flattened metaball descriptors (paper §2.2, SPEC §3)."""
