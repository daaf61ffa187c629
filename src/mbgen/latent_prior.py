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

Beside z, a size-factored, aspect-conditioned model reads each clone's factors f = (log reach,
standardised aspects) (generate.factors, `draw_factors`):

* ``independent`` — f from the parents' fitted normal, apart from z (the behaviour before
  issue #19: a flat parent's z can be read with a round parent's aspects and decodes to a
  middling grain, which shrinks the CSF / D_ns spread, experiments/clone_spread);
* ``conditional`` — f ~ p(f | z), the Gaussian conditional of a joint normal of (z, f)
  moment-matched to the parents: z's covariance is that of the aggregate posterior,
  Cov(μ) + mean σ², the cross-covariance Cov(μ, f). With a dozen parents and 128 latent
  dimensions the plain regression of f on μ would fit the parents exactly (R² = 1 once
  N − 1 ≤ dims) and draw f as a deterministic, extrapolated function of z. The encoder's own
  noise mean σ² enters z's covariance as a data-driven ridge (an inactive dimension, σ ≈ 1 and
  μ ≈ 0, gets no weight; this is the errors-in-variables attenuation), and `ridge` λ adds
  λ·I on top (shrinkage towards independence). The residual covariance
  Cov(f) − B Cov(μ, f) is positive semi-definite, so f's spread is the parents' where z says
  nothing about it. A z from N(0, I) is read through the Gaussian copula of N(0, I) and that
  normal (`draw_factors`), so f's marginal is the parents' normal;
* ``parent`` — with the aggregate prior only: the picked parent's own f plus a jitter of
  `jitter` × each factor's parents' std (a parent's posterior with its own factors, as the
  reconstruction; the jitter moves the draws away from copies);
* ``smoothed`` — with the aggregate prior only: the picked parent's f, shrunk towards the
  parents' mean and jittered so that each factor keeps the parents' mean and variance:
  f = f̄ + (f_i − f̄ + j s ε) / sqrt(1 + j²), with s the parents' std and j `jitter` (Silverman's
  shrunk smoothed bootstrap, 1986, §6.4.1, with a kernel per factor: the correlations between
  factors shrink by 1 / (1 + j²), 0.8 at j = 0.5; a kernel shaped like the factors' covariance
  would keep them too). ``parent`` widens each factor's variance by 1 + j²
  (at j = 0.5 on ottawa_100 the clones' A and V spread 15-17 % wider than the parents',
  experiments/clone_spread);
  this draw does not. The factors stay those of the parent whose z was drawn, so z and f agree:
  a z read with another grain's aspects decodes to a rounder grain (the same experiments).

References
----------
Paper §2.3 (sampling from N(0, 1)); Tomczak & Welling (2018), "VAE with a VampPrior", AISTATS;
Silverman (1986), "Density Estimation for Statistics and Data Analysis", §6.4.1 (shrunk smoothed bootstrap).
"""

from __future__ import annotations

import jax
import numpy as np

# the names are the settings' (one list, which the jax-free config checks read too)
from mbgen.vae.settings import FACTOR_DRAWS, PRIORS

__all__ = ["PRIORS", "FACTOR_DRAWS", "sample_prior", "aggregate_cov", "fit_conditional", "draw_factors"]


def sample_prior(key: jax.Array, count: int, latent: int, *, kind: str = "standard", mu=None, logvar=None,
                 scale: float = 1.0, with_pick: bool = False):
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
    pick : ndarray of shape (count,), only with `with_pick`
        The parent each latent was drawn around (``aggregate``; -1 for ``standard``).
    """
    count, latent = int(count), int(latent)
    if kind == "standard":
        z = np.asarray(jax.random.normal(key, (count, latent)))
        return (z, np.full(count, -1)) if with_pick else z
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
    z = (mu[pick] + float(scale) * np.exp(0.5 * logvar[pick]) * eps).astype(np.float32)
    return (z, pick) if with_pick else z


def aggregate_cov(mu, logvar, *, ridge: float = 0.0) -> np.ndarray:
    """Covariance of the aggregate posterior's moment-matched normal, Cov(μ) + mean σ² (+ ridge λ·I), (L, L).

    Maximum likelihood (ddof 0), as the standardiser's fits.
    """
    mu = np.asarray(mu, np.float64)
    dz = mu - mu.mean(axis=0)
    czz = dz.T @ dz / len(mu)
    if logvar is not None:
        czz = czz + np.diag(np.exp(np.asarray(logvar, np.float64)).mean(axis=0))
    return czz + float(ridge) * np.eye(mu.shape[1])


def fit_conditional(mu, logvar, factors, *, ridge: float = 0.0):
    """The Gaussian conditional f | z of the joint normal moment-matched to the parents (module docstring).

    Parameters
    ----------
    mu, logvar : ndarray of shape (N, L)
        The parents' encoder means and log-variances (logvar None: no posterior noise, a plain
        ridge regression of f on μ).
    factors : ndarray of shape (N, F)
    ridge : float
        λ >= 0 added to z's covariance diagonal.

    Returns
    -------
    (z_mean (L,), f_mean (F,), coef (F, L), resid_cov (F, F))
        f | z ~ N(f_mean + coef (z − z_mean), resid_cov).
    """
    mu = np.asarray(mu, np.float64)
    f = np.asarray(factors, np.float64)
    if mu.ndim != 2 or f.ndim != 2 or len(mu) != len(f) or len(mu) < 2:
        raise ValueError(f"generate.factors=conditional: parents' mu {mu.shape} and factors {f.shape} must be "
                         f"(N >= 2, L) and (N, F)")
    if not ridge >= 0:
        raise ValueError(f"generate.factor_ridge must be >= 0, got {ridge}")
    zm, fm = mu.mean(axis=0), f.mean(axis=0)
    dz, df = mu - zm, f - fm
    n = len(mu)
    czz = aggregate_cov(mu, logvar, ridge=ridge)
    czf = dz.T @ df / n
    cff = df.T @ df / n
    # B = Cov(f, z) Cov(z)^-1, solved (Cov(z) is symmetric positive definite once σ² or λ > 0)
    coef = np.linalg.lstsq(czz, czf, rcond=None)[0].T
    resid = cff - coef @ czf
    resid = 0.5 * (resid + resid.T)
    return zm, fm, coef, resid


def draw_factors(key: jax.Array, z, *, kind: str, mu, logvar, factors, pick=None, ridge: float = 0.0,
                 jitter: float = 0.25, prior: str = "aggregate") -> np.ndarray:
    """Each latent's factors (count, F) drawn jointly with z (``conditional``, ``parent``; module docstring).

    ``independent`` is not drawn here: it is the standardiser's own fitted normals
    (`mbgen.generate.sample_factors`). `prior` is what z was drawn from: for ``standard``
    (N(0, I)) the conditional reads z through the Gaussian copula of the two normals, z ↦
    mean + C^(1/2) z with C the aggregate covariance (`aggregate_cov`, symmetric root), so that a
    z as far out in the prior as a parent is in the aggregate gets that parent's factors, and
    f's marginal is exactly the parents' normal (without it, on cobble_20 at 4,000 steps, the
    drawn log-reach variance came out 30 % low: the parents spread more than N(0, I) along the
    directions that carry the factors; experiments/clone_spread).
    """
    z = np.asarray(z, np.float64)
    f = np.asarray(factors, np.float64)
    count, nf = len(z), f.shape[1]
    eps = np.asarray(jax.random.normal(key, (count, nf)), np.float64)
    if kind == "conditional":
        zm, fm, coef, resid = fit_conditional(mu, logvar, f, ridge=ridge)
        if prior == "standard":
            w, v = np.linalg.eigh(aggregate_cov(mu, logvar, ridge=ridge))
            z = zm + (z @ (v * np.sqrt(np.maximum(w, 0.0))) @ v.T)
        elif prior != "aggregate":
            raise ValueError(f"generate.prior: '{prior}' is not one of {list(PRIORS)}")
        w, v = np.linalg.eigh(resid)
        root = v * np.sqrt(np.maximum(w, 0.0))
        return (fm + (z - zm) @ coef.T + eps @ root.T).astype(np.float32)
    if kind in ("parent", "smoothed"):
        if pick is None or np.any(np.asarray(pick) < 0):
            raise ValueError(f"generate.factors={kind} needs generate.prior=aggregate (each draw's parent)")
        if not jitter >= 0:
            raise ValueError(f"generate.factor_jitter must be >= 0, got {jitter}")
        drawn = f[np.asarray(pick)] + float(jitter) * f.std(axis=0) * eps
        if kind == "smoothed":
            mean = f.mean(axis=0)
            drawn = mean + (drawn - mean) / np.sqrt(1.0 + float(jitter) ** 2)
        return drawn.astype(np.float32)
    raise ValueError(f"generate.factors: '{kind}' is not one of {list(FACTOR_DRAWS)}")
