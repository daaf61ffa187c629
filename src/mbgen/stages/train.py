"""Stage `train`: serialize/avatars.npz -> train/model/ (+ history.csv, training.png, checkpoint.npz).

An interrupted stage resumes from ``train/checkpoint.npz`` (`mbgen.vae.train.fit`).
"""

from __future__ import annotations

import shutil
import time

import numpy as np

from mbgen.config import AppConfig, small_set_for_stage
from mbgen.metaball import AvatarSet
from mbgen.vae.data import as_descriptors, orient_descriptors, scale_avatars
from mbgen.vae.train import active_units, decode, encode, fit, save_model, write_history_csv


def run(cfg: AppConfig, ctx) -> dict[str, float]:
    """serialize/avatars.npz → train/model/ (+ history.csv, training.png, checkpoint).

    An interrupted stage resumes from ``train/checkpoint.npz``.
    """
    from mbgen import plots

    src = ctx.artefact("serialize", "avatars.npz")
    avatars = AvatarSet.load(src)
    cfg, small = small_set_for_stage(cfg, len(avatars), ctx, "train")
    vcfg, tcfg = cfg.model, cfg.train
    desc = as_descriptors(avatars, n_control=vcfg.n_control, where=str(src))
    out = ctx.stage_dir
    t0 = time.time()
    trainer, state, history = fit(
        desc, vcfg, tcfg, checkpoint=out / "checkpoint.npz", progress_enabled=bool(cfg.progress)
    )
    seconds = time.time() - t0
    model = trainer.model(state)
    mu, logvar = encode(model, trainer.standardizer, desc)
    # the parents as the model sees them (slots matched, if so), at physical size: the decoder's
    # slot order is the prepared one, not orient_descriptors' sorted one
    prepared, parent_reach, parent_cond = trainer.standardizer.parents(desc)
    factored = tcfg.size == "factored"
    x_hat = decode(model, trainer.standardizer, mu, parent_reach if factored else None, parent_cond)
    target = scale_avatars(prepared, parent_reach) if factored else prepared
    recon_phys = float(np.mean((x_hat - target) ** 2))
    au = active_units(mu)
    meta = {
        "units": avatars.units,
        "source": str(src),
        "parents": len(avatars),
        "train": tcfg.to_dict(),
        # the small-set settings this model was trained with ({} for a larger set; config.for_parents)
        "small_set": small,
        "steps_done": int(state.step),
        "final": {key: float(history[key][-1]) for key in ("loss", "recon", "kl", "beta")},
        "active_units": au,
    }
    if "novelty_step" in history:
        meta["novelty_checks"] = {int(a): float(b) for a, b in zip(history["novelty_step"], history["novelty_copy_rate"])}
        meta["novelty_stopped"] = int(history["novelty_stopped"][0]) if "novelty_stopped" in history else None
    # reach: each parent's size (ones for a joint model), for latent arithmetic at the parents' sizes
    # cond: each parent's standardised conditions (conditional models; shape (N, 0) otherwise)
    # desc: the parents' own descriptors (canonical frame, physical size), which generate's copy
    # filter compares clones with: a conditional model's reconstructions sit too far from the
    # parents to stand in for them (measured: 11 % copies of the real parents passed that filter)
    latents = {"names": np.array(avatars.names, dtype=str), "mu": mu, "logvar": logvar, "reach": parent_reach,
               "cond": parent_cond, "desc": orient_descriptors(desc).astype(np.float32)}
    # the model goes to a temporary folder first, then is renamed: no half-written model
    tmp = out / ".model.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    save_model(tmp, model, trainer.standardizer, meta, latents)
    final = out / "model"
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    write_history_csv(out / "history.csv", history)
    plots.loss_curves(history, out / "training.png", title="training with the distribution annealer" if tcfg.annealer.enabled else "training without annealer (β = 1)")
    if ctx.tracker is not None and hasattr(ctx.tracker, "log_curve"):
        for key in ("recon", "kl", "beta", "loss"):
            ctx.tracker.log_curve(f"train/{key}", history[key], history["step"])
    for p in (out / "model", out / "history.csv", out / "training.png"):
        ctx.log_artifact(p)
    metrics = {
        "recon": meta["final"]["recon"],
        "kl": meta["final"]["kl"],
        "beta": meta["final"]["beta"],
        "recon_parents_physical": recon_phys,
        "active_units": float(au),
        "steps": float(state.step),
        "small_set": float(bool(small)),
        **({"novelty_copy_rate": float(history["novelty_copy_rate"][-1])} if "novelty_copy_rate" in history else {}),
        "seconds": seconds,
        # steps run in this call (fewer than `steps` after a resume), compile time included
        "steps_per_s": trainer.steps_run / max(seconds, 1e-9),
    }
    ctx.log_metrics(metrics)
    return metrics
