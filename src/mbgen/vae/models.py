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

__all__ = ["VAEConfig", "MLP", "Encoder", "Decoder", "VAE"]


# not frozen: Hydra merges the YAML into this schema (mbgen.config), which a read-only node refuses;
# hashable all the same, because the model keeps it as static graph data for jit
@dataclasses.dataclass(unsafe_hash=True)
class VAEConfig:
    """Sizes of the style-learner (conf/model/vae.yaml); the defaults are the paper's (§3.1).

    Parameters
    ----------
    n_control : int
        Control points per avatar; the input size is d = 4 n (160 for n = 40).
    encoder : tuple of int
        Hidden widths of the encoder MLP, input side first.
    latent : int
        Size of z.
    decoder : tuple of int
        Hidden widths of the decoder MLP, latent side first (the mirror of `encoder`).
    negative_slope : float
        Slope of the leaky ReLU for negative inputs.
    condition : int
        Size of the condition vector c the decoder reads beside z (0: an unconditional VAE, the
        paper's; the train stage sets it from `train.condition`, see `mbgen.vae.data.Standardizer`).
    """

    n_control: int = 40
    encoder: tuple[int, ...] = (1024, 512, 256, 128)
    latent: int = 128
    decoder: tuple[int, ...] = (128, 256, 512, 1024)
    negative_slope: float = 0.01
    condition: int = 0

    def __post_init__(self):
        object.__setattr__(self, "encoder", tuple(int(x) for x in self.encoder))
        object.__setattr__(self, "decoder", tuple(int(x) for x in self.decoder))
        for name, val in (("n_control", self.n_control), ("latent", self.latent)):
            if int(val) < 1:
                raise ValueError(f"model.{name} must be >= 1, got {val}")
        if int(self.condition) < 0:
            raise ValueError(f"model.condition must be >= 0, got {self.condition}")
        for name, widths in (("encoder", self.encoder), ("decoder", self.decoder)):
            if any(w < 1 for w in widths):
                raise ValueError(f"model.{name} widths must be >= 1, got {list(widths)}")

    @property
    def d(self) -> int:
        """Input dimension 4 n: (k, x, y, z) per control point."""
        return 4 * int(self.n_control)

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "encoder": list(self.encoder), "decoder": list(self.decoder)}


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
        eps = jax.random.normal(key, mu.shape, mu.dtype)
        z = mu + jnp.exp(0.5 * logvar) * eps
        return self.decode(z, c), mu, logvar
