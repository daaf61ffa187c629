"""Flax NNX modules of the style-learner VAE (paper §2.2, §3.1; SPEC §3).

Only modules live here: the encoder and decoder MLPs and the VAE that joins them through the
reparameterisation z = μ + σ ⊙ ε (paper Eq. 1). Loss, optimiser and loop are in `mbgen.vae.train`.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
from flax import nnx

from mbgen.vae.settings import VAEConfig

__all__ = ["VAEConfig", "MLP", "Encoder", "Decoder", "VAE"]


class MLP(nnx.Module):
    """Dense layers with leaky ReLU between them; the last layer is linear when `final_act` is False."""

    def __init__(self, sizes: Sequence[int], *, negative_slope: float, final_act: bool, rngs: nnx.Rngs):
        sizes = [int(s) for s in sizes]
        self.layers = nnx.List([nnx.Linear(a, b, rngs=rngs) for a, b in zip(sizes[:-1], sizes[1:])])
        self.negative_slope = float(negative_slope)
        self.final_act = bool(final_act)

    def __call__(self, x):
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last or self.final_act:
                x = nnx.leaky_relu(x, negative_slope=self.negative_slope)
        return x


class Encoder(nnx.Module):
    """x (…, d) → (μ, log σ²), each (…, latent): the MLP trunk then two linear heads."""

    def __init__(self, cfg: VAEConfig, *, rngs: nnx.Rngs):
        self.trunk = MLP((cfg.d, *cfg.encoder), negative_slope=cfg.negative_slope, final_act=True, rngs=rngs)
        width = cfg.encoder[-1] if cfg.encoder else cfg.d
        self.mu = nnx.Linear(width, cfg.latent, rngs=rngs)
        self.logvar = nnx.Linear(width, cfg.latent, rngs=rngs)

    def __call__(self, x):
        h = self.trunk(x) if len(self.trunk.layers) else x
        return self.mu(h), self.logvar(h)


class Decoder(nnx.Module):
    """z (…, latent + condition) → x̂ (…, d); the output layer is linear (standardised descriptors are unbounded)."""

    def __init__(self, cfg: VAEConfig, *, rngs: nnx.Rngs):
        self.net = MLP((cfg.latent + cfg.condition, *cfg.decoder, cfg.d), negative_slope=cfg.negative_slope,
                       final_act=False, rngs=rngs)

    def __call__(self, z):
        return self.net(z)


class VAE(nnx.Module):
    """The style-learner: encoder, reparameterisation (paper Eq. 1), decoder.

    Parameters
    ----------
    cfg : VAEConfig
    rngs : nnx.Rngs
        Initialisation randomness; the sampling noise ε is passed to `__call__` as a key instead,
        so a jitted training step stays a pure function of (state, batch, key).

    References
    ----------
    Paper §2.2, Eq. 1; §3.1 (sizes).
    """

    def __init__(self, cfg: VAEConfig, *, rngs: nnx.Rngs):
        self.cfg = cfg
        self.encoder = Encoder(cfg, rngs=rngs)
        self.decoder = Decoder(cfg, rngs=rngs)

    def encode(self, x):
        """Standardised descriptors (…, d) → (μ, log σ²)."""
        return self.encoder(x)

    def decode(self, z, c=None):
        """Latents (…, latent) and, for a conditional model, conditions c (…, condition) → standardised descriptors (…, d)."""
        if self.cfg.condition:
            if c is None or c.shape[-1] != self.cfg.condition:
                raise ValueError(f"VAE.decode: this model reads a condition of size {self.cfg.condition} beside z, "
                                 f"got {None if c is None else c.shape}")
            z = jnp.concatenate([z, jnp.broadcast_to(c, z.shape[:-1] + c.shape[-1:]).astype(z.dtype)], axis=-1)
        return self.decoder(z)

    def __call__(self, x, key: jax.Array, c=None):
        """Returns (x̂, μ, log σ²) with z = μ + σ ⊙ ε, ε ~ N(0, I) drawn from `key` (q(z | x); c goes to the decoder)."""
        mu, logvar = self.encode(x)
        return self.decode(self.sample(mu, logvar, key), c), mu, logvar

    @staticmethod
    def sample(mu, logvar, key: jax.Array):
        """z = μ + σ ⊙ ε with ε ~ N(0, I) drawn from `key` (paper Eq. 1), one ε per row of μ."""
        eps = jax.random.normal(key, mu.shape, mu.dtype)
        return mu + jnp.exp(0.5 * logvar) * eps
