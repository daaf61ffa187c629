"""Stage `prior_check`: is the aggregate posterior of the encoded parents the paper's N(0, I) prior,
and did the latent space collapse? (SPEC §6, `mbgen.prior`)
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from mbgen import plots
from mbgen.config import AppConfig
from mbgen.io.files import atomic_write
from mbgen.metaball import AvatarSet
from mbgen.prior import (check_prior, clone_features, compare_features, decoded_units, encode_parents, load_decoder,
                         posterior_predictive, verdict_markdown)

log = logging.getLogger(__name__)


def run(cfg: AppConfig, ctx) -> dict[str, float]:
    """Encode the parents, fit the aggregate posterior, write the verdict.

    Reads ``serialize/avatars.npz`` and ``train/model``; writes ``prior_check/summary.csv`` (one row
    per latent dimension), ``verdict.md``, ``intervals.png``, ``kl.png`` and, when
    ``prior_check.ppc.clones > 0``, ``ppc.csv`` and ``ppc_features.csv``.
    """
    pc = cfg.prior_check
    avatars = AvatarSet.load(ctx.artefact("serialize", "avatars.npz"))
    model_dir = ctx.artefact("train", "model")
    mu, sigma = encode_parents(model_dir, avatars.vectors())
    result = check_prior(
        mu, sigma, chains=pc.chains, warmup=pc.warmup, samples=pc.samples, seed=pc.seed,
        chain_method=pc.chain_method, likelihood=pc.likelihood, loc_prior_scale=pc.loc_prior_scale,
        scale_prior_scale=pc.scale_prior_scale, interval_mass=pc.interval_mass,
        familywise_alpha=pc.familywise_alpha, active_threshold=pc.active_threshold,
        collapse_fraction=pc.collapse_fraction, collapse_kl=pc.collapse_kl, max_rhat=pc.max_rhat,
        min_ess=pc.min_ess, progress=cfg.progress,
    )
    out = ctx.stage_dir
    ppc = None
    ppc_note = ""
    metrics = {k: float(v) for k, v in result.flags.items()}
    metrics.update({k: float(v) for k, v in result.counts.items()})
    metrics["nuts_seconds"] = result.seconds
    if pc.ppc.clones > 0:
        decode = load_decoder(model_dir)
        draws = posterior_predictive(decode, result.samples, clones=pc.ppc.clones, rng=np.random.default_rng([pc.seed, 7]))
        f_prior, rej_prior = clone_features(draws["prior"], resolution=pc.ppc.resolution, progress=cfg.progress)
        f_agg, rej_agg = clone_features(draws["aggregate"], resolution=pc.ppc.resolution, progress=cfg.progress)
        ppc = compare_features(f_prior, f_agg)
        ppc_note = f"{pc.ppc.clones} each; rejected {rej_prior} prior / {rej_agg} aggregate"
        feats = pd.concat([f_prior.assign(source="prior"), f_agg.assign(source="aggregate")], ignore_index=True)
        atomic_write(out / "ppc.csv", lambda t: ppc.to_csv(t, index=False))
        atomic_write(out / "ppc_features.csv", lambda t: feats.to_csv(t, index=False))
        metrics.update({"ppc_rejected_prior": rej_prior, "ppc_rejected_aggregate": rej_agg})
        metrics.update({f"ppc_ks_{r.feature}": float(r.ks) for _, r in ppc.iterrows()})
    atomic_write(out / "summary.csv", lambda t: result.table.to_csv(t, index=False))
    plots.prior_intervals(result.table, out / "intervals.png", interval_mass=pc.interval_mass)
    plots.prior_kl(result.table, out / "kl.png")
    text = verdict_markdown(result, interval_mass=pc.interval_mass, active_threshold=pc.active_threshold,
                            chains=pc.chains, samples=pc.samples, ppc=ppc, ppc_note=ppc_note,
                            units=decoded_units(model_dir))
    atomic_write(out / "verdict.md", lambda t: Path(t).write_text(text))
    log.info("prior check: %s", result.verdict)
    ctx.set_tags({"verdict": result.verdict})
    ctx.log_metrics(metrics)
    for name in ("summary.csv", "verdict.md", "intervals.png", "kl.png"):
        ctx.log_artifact(out / name)
    return metrics
