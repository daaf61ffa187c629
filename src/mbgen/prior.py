"""Prior check (SPEC §6): is the learned latent space the paper's N(0, I) prior?

The paper's generation decodes z ~ N(0, I) (`generate.prior=standard`; the default draws from the
aggregate posterior itself, `mbgen.latent_prior`, and then this check says whether the latent space
collapsed and whether N(0, I) would do as well). N(0, I) gives parent-like grains only if the *aggregate posterior*
of the encoded parents, q(z) = (1/N) Σ_i N(z; μ_i, diag σ_i²), is close to that prior, and only
if the latent space did not collapse (every q(z | x_i) ≈ N(0, 1), so z carries no information).

This module holds

* `model` — the NumPyro model (a plain function with named sites and plates, STYLE habit 8):
  per latent dimension d an aggregate location ``loc[d]`` and scale ``scale[d]`` with weak
  priors; the encoder's σ enters the likelihood. All D dimensions are one vectorised model
  (a plate over dimensions), so one NUTS run serves all of them.
* `check_prior` — the runner: NUTS with several chains, per-dimension posterior intervals,
  R-hat and effective sample size, KL to the prior, active units and the flags.
* `posterior_predictive` — latents from the prior vs from the fitted aggregate posterior, decoded
  by any callable, for the posterior-predictive feature comparison.
* the stage is `mbgen.stages.prior_check`.

References
----------
Paper Eq. 2 (the VAE loss whose KL term pulls each q(z | x) towards N(0, I)).
Burda, Grosse & Salakhutdinov (2016), "Importance Weighted Autoencoders", ICLR, §5.2: a latent
unit u is *active* when A_u = Cov_x(E_{u ~ q(u|x)}[u]) > 0.01.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np

log = logging.getLogger(__name__)

__all__ = [
    "PriorCheck",
    "check_prior",
    "encode_parents",
    "load_decoder",
    "model",
    "moment_estimate",
    "posterior_predictive",
]

LIKELIHOODS = ("aggregate", "marginal")


# ----------------------------------------------------------------------------------------------
# the model
# ----------------------------------------------------------------------------------------------
def model(mu, sigma=None, *, loc_prior_scale: float = 5.0, scale_prior_scale: float = 5.0,
          likelihood: str = "aggregate"):
    """NumPyro model of the aggregate posterior, one Gaussian per latent dimension.

    Parameters
    ----------
    mu : array of shape (N, D)
        Encoder means of the N parents.
    sigma : array of shape (N, D) or None
        Encoder standard deviations (exp(½ log σ²)). None treats the latents as points (σ = 0).
    loc_prior_scale, scale_prior_scale : float
        Weak priors: loc[d] ~ Normal(0, loc_prior_scale), scale[d] ~ HalfNormal(scale_prior_scale).
    likelihood : {"aggregate", "marginal"}
        ``"aggregate"`` (default): each grain contributes the expected log-density of its encoder
        posterior under N(loc, scale),
        E_{z ~ N(μ_i, σ_i)} log N(z; loc, scale)
        = −log scale − ½ log 2π − ((μ_i − loc)² + σ_i²) / (2 scale²).
        This is the many-draws limit of observing draws z_i ~ q(z | x_i), each grain weighted
        once; its maximum is the moment match loc = mean μ, scale² = Var μ + mean σ² (law of
        total variance), i.e. it fits N(loc, scale) to the mixture that generation should
        reproduce. An encoder that is the exact posterior under a N(0, 1) prior gives scale = 1.
        ``"marginal"``: μ_i ~ N(loc, √(scale² + σ_i²)), a measurement-error model in which scale
        is the spread of the grains' "true" latents once encoder noise is removed
        (scale² ≈ Var μ − mean σ²). It answers a different question and flags a collapsed
        encoder (μ ≈ 0, σ ≈ 1) also as a scale mismatch.

    Notes
    -----
    Sites: ``loc`` and ``scale`` (plate ``dims``, size D), and the per-grain likelihood term
    ``z`` (plates ``grains`` × ``dims``).
    """
    import jax.numpy as jnp
    import numpyro
    import numpyro.distributions as dist

    if likelihood not in LIKELIHOODS:
        raise ValueError(f"prior model: likelihood '{likelihood}' is not one of {LIKELIHOODS}")
    n, d = mu.shape
    dims = numpyro.plate("dims", d, dim=-1)
    with dims:
        loc = numpyro.sample("loc", dist.Normal(0.0, loc_prior_scale))
        scale = numpyro.sample("scale", dist.HalfNormal(scale_prior_scale))
    with numpyro.plate("grains", n, dim=-2), dims:
        if sigma is None:
            numpyro.sample("z", dist.Normal(loc, scale), obs=mu)
        elif likelihood == "marginal":
            numpyro.sample("z", dist.Normal(loc, jnp.sqrt(scale**2 + sigma**2)), obs=mu)
        else:
            expected = -jnp.log(scale) - 0.5 * jnp.log(2 * jnp.pi) - ((mu - loc) ** 2 + sigma**2) / (2 * scale**2)
            numpyro.factor("z", expected)


# ----------------------------------------------------------------------------------------------
# the runner
# ----------------------------------------------------------------------------------------------
@dataclasses.dataclass
class PriorCheck:
    """Result of `check_prior`.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per latent dimension (columns documented in `check_prior`).
    flags : dict of str -> bool
        ``collapse``, ``location_mismatch``, ``scale_mismatch``, ``not_converged``.
    counts : dict of str -> float
        Active units, dimensions outside each interval, the chance threshold, R-hat/ESS extremes.
    samples : dict of str -> ndarray of shape (chains, samples, D)
        Posterior draws of ``loc`` and ``scale``.
    seconds : float
        Wall time of the NUTS run (compilation included).
    """

    table: "object"
    flags: dict
    counts: dict
    samples: dict
    seconds: float

    @property
    def verdict(self) -> str:
        """``pass`` or the raised flags joined by ", " (convergence is reported separately)."""
        names = {"collapse": "collapse", "location_mismatch": "location mismatch", "scale_mismatch": "scale mismatch"}
        raised = [v for k, v in names.items() if self.flags[k]]
        return ", ".join(raised) if raised else "pass"


def _validate(mu, sigma) -> tuple[np.ndarray, np.ndarray]:
    mu = np.asarray(mu, dtype=np.float64)
    if mu.ndim != 2 or mu.shape[0] < 2 or mu.shape[1] < 1:
        raise ValueError(f"prior check: mu must have shape (N >= 2 grains, D >= 1 dims); got {mu.shape}")
    if not np.all(np.isfinite(mu)):
        raise ValueError(f"prior check: mu has {int(np.sum(~np.isfinite(mu)))} non-finite entries")
    if sigma is None:
        return mu, np.zeros_like(mu)
    sigma = np.asarray(sigma, dtype=np.float64)
    if sigma.shape != mu.shape:
        raise ValueError(f"prior check: sigma has shape {sigma.shape}, mu has {mu.shape}; they must match")
    if not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
        raise ValueError("prior check: sigma must be finite and > 0 everywhere (it is exp(½ log σ²))")
    return mu, sigma


def moment_estimate(mu, sigma=None) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form moments of the aggregate posterior per dimension.

    Returns
    -------
    loc, scale : ndarray of shape (D,)
        loc = mean_i μ_i, scale = √(Var_i μ_i + mean_i σ_i²) (law of total variance): the maximum
        of the ``"aggregate"`` likelihood of `model`, used as a cross-check and a baseline.
    """
    mu, sigma = _validate(mu, sigma)
    return mu.mean(0), np.sqrt(mu.var(0) + (sigma**2).mean(0))


def gaussian_kl(loc, scale):
    """KL(N(loc, scale²) ‖ N(0, 1)) elementwise, in nats (the KL term of paper Eq. 2)."""
    scale2 = np.asarray(scale) ** 2
    return 0.5 * (scale2 + np.asarray(loc) ** 2 - 1.0 - np.log(scale2))


def chance_threshold(dims: int, interval_mass: float, alpha: float) -> int:
    """Most dimensions that may fall outside their interval by chance when all D match.

    With D independent dimensions each missing its `interval_mass` interval with probability
    1 − mass, the count of misses is Binomial(D, 1 − mass); a check over 128 dimensions at 95 %
    would otherwise flag about 6 dimensions of a perfect N(0, I). A dataset-level flag is raised
    only when the count exceeds this binomial (1 − alpha) quantile.
    """
    from scipy.stats import binom

    return int(binom.ppf(1.0 - alpha, dims, 1.0 - interval_mass))


def check_prior(mu, sigma=None, *, chains: int = 4, warmup: int = 500, samples: int = 500, seed: int = 0,
                chain_method: str = "vectorized", likelihood: str = "aggregate", loc_prior_scale: float = 5.0,
                scale_prior_scale: float = 5.0, interval_mass: float = 0.95, familywise_alpha: float = 0.01,
                active_threshold: float = 0.01, collapse_fraction: float = 0.02, collapse_kl: float = 0.01,
                max_rhat: float = 1.05, min_ess: float = 100.0, progress: bool = False) -> PriorCheck:
    """Fit `model` with NUTS and judge the latent space against the N(0, I) prior.

    Parameters
    ----------
    mu, sigma : array of shape (N, D)
        Encoder means and standard deviations of the N parents (sigma None: point latents).
    chains, warmup, samples, seed : int
        NUTS settings; chains run with `chain_method` ("vectorized" or "sequential" on one CPU
        device; "parallel" needs ``numpyro.set_host_device_count`` called by the user beforehand).
    likelihood, loc_prior_scale, scale_prior_scale
        Passed to `model`.
    interval_mass : float
        Mass of the equal-tailed posterior intervals of loc and scale.
    familywise_alpha : float
        A location/scale flag needs more dimensions outside than `chance_threshold` allows.
    active_threshold : float
        Unit d is active when Var_i(μ_id) > active_threshold (Burda et al. 2016 use 0.01).
    collapse_fraction, collapse_kl : float
        Collapse: fewer than collapse_fraction·D active units, or the mean per-grain KL below
        collapse_kl nats in every dimension.
    max_rhat, min_ess : float
        Convergence: ``not_converged`` when any R-hat exceeds max_rhat or any ESS is below min_ess.

    Returns
    -------
    PriorCheck
        ``table`` columns: dim; loc_mean, loc_lo, loc_hi; scale_mean, scale_lo, scale_hi;
        loc_rhat, scale_rhat, loc_ess, scale_ess; kl_agg (posterior mean of
        KL(N(loc, scale) ‖ N(0, 1))), kl_agg_lo, kl_agg_hi; kl_grain (mean over grains of
        KL(q(z_d | x_i) ‖ N(0, 1)), the per-dimension term of paper Eq. 2); var_mu; active;
        loc_outside (0 outside the loc interval); scale_outside (1 outside the scale interval);
        moment_loc, moment_scale (`moment_estimate`).
    """
    import jax
    import pandas as pd
    from numpyro.diagnostics import effective_sample_size, split_gelman_rubin
    from numpyro.infer import MCMC, NUTS

    mu, sig = _validate(mu, sigma)
    if not 0 < interval_mass < 1:
        raise ValueError(f"prior check: interval_mass must be in (0, 1); got {interval_mass}")
    if chains < 1 or warmup < 0 or samples < 4:
        # split R-hat and ESS need at least 4 draws per chain
        raise ValueError(f"prior check: need chains >= 1, warmup >= 0, samples >= 4; got {chains}, {warmup}, {samples}")
    n, d = mu.shape
    kernel = NUTS(model)
    mcmc = MCMC(kernel, num_warmup=warmup, num_samples=samples, num_chains=chains, chain_method=chain_method,
                progress_bar=progress)
    t0 = time.perf_counter()
    mcmc.run(jax.random.PRNGKey(seed), mu, None if sigma is None else sig, loc_prior_scale=loc_prior_scale,
             scale_prior_scale=scale_prior_scale, likelihood=likelihood)
    draws = {k: np.asarray(v) for k, v in mcmc.get_samples(group_by_chain=True).items() if k in ("loc", "scale")}
    seconds = time.perf_counter() - t0

    lo_q, hi_q = (1 - interval_mass) / 2, 1 - (1 - interval_mass) / 2
    flat = {k: v.reshape(-1, d) for k, v in draws.items()}
    kl_draws = gaussian_kl(flat["loc"], flat["scale"])
    var_mu = mu.var(0)
    # point latents (sigma None) have no per-grain KL
    kl_grain = gaussian_kl(mu, sig).mean(0) if sigma is not None else np.full(d, np.nan)
    m_loc, m_scale = moment_estimate(mu, None if sigma is None else sig)
    table = pd.DataFrame({"dim": np.arange(d)})
    for k in ("loc", "scale"):
        table[f"{k}_mean"] = flat[k].mean(0)
        table[f"{k}_lo"], table[f"{k}_hi"] = np.quantile(flat[k], [lo_q, hi_q], axis=0)
    for k in ("loc", "scale"):
        # R-hat needs >= 2 chains; with one chain it is undefined, not 1
        table[f"{k}_rhat"] = split_gelman_rubin(draws[k]) if chains > 1 else np.nan
        table[f"{k}_ess"] = effective_sample_size(draws[k])
    table["kl_agg"] = kl_draws.mean(0)
    table["kl_agg_lo"], table["kl_agg_hi"] = np.quantile(kl_draws, [lo_q, hi_q], axis=0)
    table["kl_grain"] = kl_grain
    table["var_mu"] = var_mu
    table["active"] = var_mu > active_threshold
    table["loc_outside"] = (table["loc_lo"] > 0) | (table["loc_hi"] < 0)
    table["scale_outside"] = (table["scale_lo"] > 1) | (table["scale_hi"] < 1)
    table["moment_loc"], table["moment_scale"] = m_loc, m_scale

    allowed = chance_threshold(d, interval_mass, familywise_alpha)
    n_active = int(table["active"].sum())
    kl_zero = bool(sigma is not None and np.all(kl_grain < collapse_kl))
    rhat_max = float(np.nanmax(table[["loc_rhat", "scale_rhat"]].to_numpy())) if chains > 1 else float("nan")
    ess_min = float(table[["loc_ess", "scale_ess"]].to_numpy().min())
    counts = {
        "dims": d,
        "grains": n,
        "active_units": n_active,
        "loc_outside": int(table["loc_outside"].sum()),
        "scale_outside": int(table["scale_outside"].sum()),
        "outside_allowed_by_chance": allowed,
        "kl_agg_total": float(table["kl_agg"].sum()),
        "kl_grain_total": float(np.nansum(kl_grain)),
        "rhat_max": rhat_max,
        "ess_min": ess_min,
    }
    flags = {
        "collapse": bool(n_active < collapse_fraction * d or kl_zero),
        "location_mismatch": counts["loc_outside"] > allowed,
        "scale_mismatch": counts["scale_outside"] > allowed,
        "not_converged": bool((chains > 1 and rhat_max > max_rhat) or ess_min < min_ess),
    }
    return PriorCheck(table=table, flags=flags, counts=counts, samples=draws, seconds=seconds)


# ----------------------------------------------------------------------------------------------
# the trained model: the two places that know the VAE's API
# ----------------------------------------------------------------------------------------------
def encode_parents(model_dir, avatars) -> tuple[np.ndarray, np.ndarray]:
    """Encode parent descriptors with the trained VAE.

    Parameters
    ----------
    model_dir : path
        ``train/model`` of a run.
    avatars : ndarray of shape (N, 4n)
        Parent descriptors (`AvatarSet.vectors`), physical units.

    Returns
    -------
    mu, sigma : ndarray of shape (N, D)
        Encoder means and standard deviations σ = exp(½ log σ²).

    Notes
    -----
    Uses ``mbgen.vae.train.load_model`` and ``mbgen.vae.train.encode`` (which puts descriptors in
    their principal frame first, `mbgen.vae.data.orient_descriptors`, in float64 so that near-symmetric grains get the same frame as in
    training). This and `load_decoder` are the only places that know the VAE's API.
    """
    from mbgen.vae.train import encode, load_model

    x = np.asarray(avatars, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] % 4 or not np.all(np.isfinite(x)):
        raise ValueError(f"encode_parents: descriptors must be a finite (N, 4n) array; got shape {x.shape}")
    vae, standardizer, _ = load_model(Path(model_dir))
    mu, logvar = encode(vae, standardizer, x.reshape(len(x), -1, 4))
    return np.asarray(mu, dtype=np.float64), np.exp(0.5 * np.asarray(logvar, dtype=np.float64))


def load_decoder(model_dir) -> Callable[[np.ndarray], np.ndarray]:
    """A callable z (c, D) -> descriptors (c, 4n) in physical units, anomaly-cleaned (k < 0 -> 0).

    A size-factored model (``train.size=factored``) decodes at unit reach: size is drawn apart from
    the latent, so prior and aggregate latents are compared on shape alone. A conditional model
    (``train.condition=aspect``) gets aspects drawn from the parents' fitted normal, as generation
    draws them, with the same fixed key for every call: both sources see the same conditions.

    Uses generation's own decoding (``mbgen.generate.decode_latents``: decode, undo the
    standardisation, clean anomalies) so the check sees exactly what generation would produce.
    """
    import jax

    from mbgen.generate import decode_latents
    from mbgen.vae.train import load_model

    vae, standardizer, _ = load_model(Path(model_dir))

    def decode(z):
        z = np.asarray(z, dtype=np.float32)
        cond = standardizer.sample_conditions(jax.random.key(0), len(z)) if standardizer.condition_dim else None
        return np.asarray(decode_latents(vae, standardizer, z, cond=cond), dtype=np.float64).reshape(len(z), -1)

    return decode


# ----------------------------------------------------------------------------------------------
# posterior-predictive check
# ----------------------------------------------------------------------------------------------
def posterior_predictive(decode: Callable[[np.ndarray], np.ndarray], samples: dict, *, clones: int,
                         rng: np.random.Generator | int) -> dict[str, np.ndarray]:
    """Latents from the prior and from the fitted aggregate posterior, decoded.

    Parameters
    ----------
    decode : callable
        z of shape (c, D) -> descriptors of shape (c, 4n).
    samples : dict
        ``loc``, ``scale`` posterior draws of shape (chains, samples, D) (`PriorCheck.samples`).
    clones : int
        Latents per source.
    rng : numpy Generator or int seed

    Returns
    -------
    dict with ``z_prior``, ``z_aggregate`` (clones, D) and ``prior``, ``aggregate`` (clones, 4n).
    Each aggregate latent uses its own posterior draw of (loc, scale), so parameter uncertainty
    is carried into the predictive.
    """
    rng = np.random.default_rng(rng)
    loc = np.asarray(samples["loc"]).reshape(-1, np.shape(samples["loc"])[-1])
    scale = np.asarray(samples["scale"]).reshape(loc.shape)
    pick = rng.integers(0, len(loc), size=clones)
    z_prior = rng.standard_normal((clones, loc.shape[1]))
    z_agg = loc[pick] + scale[pick] * rng.standard_normal((clones, loc.shape[1]))
    return {"z_prior": z_prior, "z_aggregate": z_agg, "prior": decode(z_prior), "aggregate": decode(z_agg)}


def clone_features(vectors, *, resolution: int, progress: bool = False):
    """Shape features of decoded descriptors; avatars that do not mesh are counted, not featured.

    The features are `mbgen.features.shape_features` (A, V, CSF, Dn, Ds, Dns, phi, C).

    Returns
    -------
    features : pandas.DataFrame, one row per avatar that meshed
    rejected : int
    """
    import pandas as pd

    from mbgen.metaball import Metaball
    from mbgen.progress import progress as bar

    from mbgen.features import shape_features

    rows, rejected = [], 0
    for v in bar(np.asarray(vectors), desc="ppc features", enabled=progress):
        try:
            rows.append(dict(shape_features(Metaball.from_vector(v).mesh(resolution))))
        except ValueError:  # empty, sub-voxel or unmeshable solid: a rejected clone, as generation would reject it
            rejected += 1
    return pd.DataFrame(rows), rejected


def compare_features(prior, aggregate):
    """Per feature: mean and std of each source, relative mean difference, two-sample KS."""
    import pandas as pd
    from scipy.stats import ks_2samp

    out = []
    for name in prior.columns:
        a, b = prior[name].to_numpy(float), aggregate[name].to_numpy(float)
        ks = ks_2samp(a, b) if len(a) and len(b) else None
        out.append({
            "feature": name,
            "prior_mean": a.mean() if len(a) else np.nan, "prior_std": a.std(ddof=1) if len(a) > 1 else np.nan,
            "aggregate_mean": b.mean() if len(b) else np.nan,
            "aggregate_std": b.std(ddof=1) if len(b) > 1 else np.nan,
            "rel_mean_diff": (a.mean() - b.mean()) / abs(b.mean()) if len(a) and len(b) and b.mean() else np.nan,
            "ks": ks.statistic if ks else np.nan, "ks_p": ks.pvalue if ks else np.nan,
        })
    return pd.DataFrame(out)


# ----------------------------------------------------------------------------------------------
# the stage
# ----------------------------------------------------------------------------------------------
def decoded_units(model_dir) -> str:
    """The length unit of the features of `load_decoder`'s avatars: the parents' unit for a joint
    model, ``"reach"`` for a size-factored one (it decodes shapes at unit reach)."""
    import json

    path = Path(model_dir) / "config.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read the saved model's units ({exc})") from None
    if (meta.get("train") or {}).get("size") == "factored":
        return "reach"
    return str(meta.get("units") or "")


def verdict_markdown(result: PriorCheck, *, interval_mass: float, active_threshold: float, chains: int,
                     samples: int, ppc=None, ppc_note: str = "", units: str = "") -> str:
    """The short Markdown verdict shown in the run summary; `units` is the length unit of the
    posterior-predictive features (`decoded_units`)."""
    from mbgen.features import feature_unit

    c, f = result.counts, result.flags
    yes = lambda b: "**yes**" if b else "no"
    pct = f"{100 * interval_mass:g} %"
    lines = [
        f"**Verdict: {result.verdict}** ({c['dims']} latent dims, {c['grains']} grains; NUTS {chains} chains × "
        f"{samples} draws, R-hat max {c['rhat_max']:.3f}, ESS min {c['ess_min']:.0f}"
        + ("; **not converged**" if f["not_converged"] else "") + ")",
        "",
        "| check | count | flag |",
        "|---|---|---|",
        f"| active units (Var μ > {active_threshold:g}) | {c['active_units']} / {c['dims']} | collapse: {yes(f['collapse'])} |",
        f"| 0 outside loc {pct} interval | {c['loc_outside']} (chance allows {c['outside_allowed_by_chance']}) "
        f"| location mismatch: {yes(f['location_mismatch'])} |",
        f"| 1 outside scale {pct} interval | {c['scale_outside']} (chance allows {c['outside_allowed_by_chance']}) "
        f"| scale mismatch: {yes(f['scale_mismatch'])} |",
        f"| KL(q_agg ‖ N(0,1)), sum over dims | {c['kl_agg_total']:.3g} nats | |",
        f"| mean per-grain KL, sum over dims | {c['kl_grain_total']:.3g} nats | |",
    ]
    if ppc is not None:
        lines += ["", "Posterior predictive: clones decoded from z ~ N(0, I) vs z ~ fitted aggregate"
                  + (f" ({ppc_note})" if ppc_note else ""), "",
                  "| feature | unit | prior mean | aggregate mean | rel. diff | KS |", "|---|---|---|---|---|---|"]
        for _, r in ppc.iterrows():
            unit = feature_unit(r.feature, units) or "–"
            lines.append(f"| {r.feature} | {unit} | {r.prior_mean:.4g} | {r.aggregate_mean:.4g} | {r.rel_mean_diff:+.3f} "
                         f"| {r.ks:.3f} |")
        if units == "reach":
            lines += ["", "Lengths are in units of the grain's reach: a size-factored model (train.size=factored) "
                      "decodes shapes at unit reach and draws sizes apart."]
    return "\n".join(lines) + "\n"
