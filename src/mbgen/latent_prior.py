"""The distribution generation draws z from (generate.prior).

* ``standard`` — z ~ N(0, I), the paper's (§2.3): right only if the encoded parents' aggregate
  posterior q(z) = (1/N) Σ_i q(z | x_i) fills N(0, I), which a dozen grains do not (the prior
  check's KL and active units, experiments/clone_spread).
* ``aggregate`` — z ~ q(z) itself: a parent i drawn uniformly, then z ~ N(μ_i, (s σ_i)²) with its
  encoder posterior's mean and standard deviation and a width factor s (`scale`; 1 is the exact
  aggregate posterior, larger spreads draws further from each parent, trading spread for fewer
  copies). This is the learned prior of the two-stage and "VampPrior" readings of a VAE
  (Tomczak & Welling 2018, with the training data as pseudo-inputs); with a dozen parents it
  is the mixture itself, since no richer fit is supported by so few points.

References
----------
Paper §2.3 (sampling from N(0, 1)); Tomczak & Welling (2018), "VAE with a VampPrior", AISTATS.
"""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["PRIORS", "sample_prior"]

PRIORS = ("standard", "aggregate")


def sample_prior(key: jax.Array, count: int, latent: int, *, kind: str = "standard", mu=None, logvar=None,
                 scale: float = 1.0) -> np.ndarray:
    """`count` latents of size `latent` from the prior `kind` (see the module docstring).

    Parameters
    ----------
    key : jax.Array
    count, latent : int
    kind : {"standard", "aggregate"}
    mu, logvar : ndarray of shape (N, latent)
        The parents' encoder means and log-variances (``aggregate`` only).
    scale : float
        Width factor s of each parent's posterior (``aggregate`` only), > 0.

    Returns
    -------
    ndarray of shape (count, latent)
        For ``standard`` the same draw as `mbgen.generate.sample_latents` with this key.
    """
    count, latent = int(count), int(latent)
    if kind == "standard":
        return np.asarray(jax.random.normal(key, (count, latent)))
    if kind != "aggregate":
        raise ValueError(f"generate.prior: '{kind}' is not one of {list(PRIORS)}")
    if mu is None or logvar is None:
        raise ValueError("generate.prior=aggregate needs the parents' encoder means and log-variances")
    mu, logvar = np.asarray(mu, np.float64), np.asarray(logvar, np.float64)
    if mu.ndim != 2 or mu.shape != logvar.shape or mu.shape[1] != latent or len(mu) < 1:
        raise ValueError(f"generate.prior=aggregate: parents' mu {mu.shape} and logvar {logvar.shape} must both be "
                         f"(N >= 1, {latent})")
    if not scale > 0:
        raise ValueError(f"generate.prior_scale must be > 0, got {scale}")
    k_pick, k_eps = jax.random.split(key)
    pick = np.asarray(jax.random.randint(k_pick, (count,), 0, len(mu)))
    eps = np.asarray(jax.random.normal(k_eps, (count, latent)), np.float64)
    return (mu[pick] + float(scale) * np.exp(0.5 * logvar[pick]) * eps).astype(np.float32)
