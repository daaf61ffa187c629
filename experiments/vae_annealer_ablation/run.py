"""Annealer ablation: the style-learner trained with the distribution annealer on vs off.

For each setting: KL term and reconstruction at the end of training (mean of the last 200 steps),
active latent units (Var over parents of μ_j > 0.01), and the relative errors of the mean and the
standard deviation of volume V and sphericity φ of 300 clones against the parents.

    PYTHONPATH=src python experiments/vae_annealer_ablation/run.py [--avatars PATH] [--steps 3000]

Without --avatars it uses a seeded synthetic set of 24 blob avatars (n = 40, µm). Writes
--out (default results.md) beside this file (with date and machine) and prints it.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import jax
import numpy as np

from mbgen.generate import _feature_table, decode_latents, sample_latents
from mbgen.metaball import AvatarSet
from mbgen.vae.train import AnnealerConfig, AugmentConfig, TrainConfig, active_units, encode, fit
from mbgen.vae.models import VAEConfig

HERE = Path(__file__).resolve().parent


def blobs(N=24, n=40, seed=1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ax = rng.uniform(150, 300, (N, 1, 3))
    u = rng.normal(0, 1, (N, n, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    c = u * ax * rng.uniform(0.3, 0.7, (N, n, 1))
    k = rng.uniform(0.5, 1.5, (N, n)) * (ax.mean(axis=(1, 2))[:, None] * 0.35) ** 2
    return np.concatenate([k[..., None], c], -1)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--avatars", type=Path, default=None)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--anneal-steps", type=int, default=1000)
    p.add_argument("--recon-weights", type=float, nargs="+", default=[1.0, 100.0])
    p.add_argument("--clones", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results.md", help="file name of the table, beside this script")
    p.add_argument("--no-shuffle", action="store_true", help="turn control-point shuffling off")
    args = p.parse_args()
    desc = blobs() if args.avatars is None else AvatarSet.load(args.avatars).vectors().reshape(-1, 40, 4)
    source = "synthetic blobs (24, seed 1)" if args.avatars is None else str(args.avatars)
    names = ["V", "phi"]
    _, parent_f = _feature_table(desc, names, resolution=32, coarse=16, max_pieces=None)
    rows = []
    for w in args.recon_weights:
        for enabled in (True, False):
            tcfg = TrainConfig.paper(steps=args.steps, seed=args.seed, recon_weight=w, checkpoint_every=0,
                                     augment=AugmentConfig(rotations=9, shuffle=not args.no_shuffle),
                                     annealer=AnnealerConfig(enabled=enabled, steps=args.anneal_steps))
            t0 = time.time()
            trainer, state, hist = fit(desc, VAEConfig(), tcfg)
            secs = time.time() - t0
            model = trainer.model(state)
            mu, _ = encode(model, trainer.standardizer, desc)
            z = sample_latents(jax.random.key(args.seed + 7), args.clones, model.cfg.latent)
            clones = decode_latents(model, trainer.standardizer, z)
            valid, cf = _feature_table(clones, names, resolution=32, coarse=16, max_pieces=1)
            errs = []
            for j in range(len(names)):
                pv, cv = parent_f[:, j][np.isfinite(parent_f[:, j])], cf[valid, j]
                errs += [abs(cv.mean() - pv.mean()) / abs(pv.mean()), abs(cv.std() - pv.std()) / pv.std()]
            rows.append((w, enabled, hist["kl"][-200:].mean(), hist["recon"][-200:].mean(), active_units(mu),
                         int(valid.sum()), *errs, secs))
            print(rows[-1], flush=True)
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {platform.node()} ({platform.processor() or platform.machine()}), "
        f"data: {source}, {args.steps} steps, annealer over {args.anneal_steps} steps, batch 64, paper model sizes, "
        f"{args.clones} clones, shuffling {'off' if args.no_shuffle else 'on'}, 9 rotations.",
        "",
        "| recon weight | annealer | final KL | final recon | active units | valid clones | V mean err | V std err | φ mean err | φ std err | train s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r[0]:g} | {'on' if r[1] else 'off'} | {r[2]:.4f} | {r[3]:.4f} | {r[4]} | {r[5]}/{args.clones} | "
                     + " | ".join(f"{100 * e:.1f} %" for e in r[6:10]) + f" | {r[10]:.0f} |")
    text = "\n".join(lines) + "\n"
    (HERE / args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
