"""Collapse flag, copy and piece rates (and optionally feature errors) of trained runs (issue #19 item 3).

For each run folder: the latent usage with the prior check's definitions (active unit:
Var_i μ_id > prior_check.active_threshold; collapse: fewer than collapse_fraction × D active
units, or the mean per-grain KL below collapse_kl nats in every unit), computed from the
parents' saved posteriors (train/model/latents.npz) without the NUTS fit; then `--count` clones
drawn as generation draws them with its defaults (z ~ N(0, I), factors independent), through its
validity check (screen 24, settled at 64, one piece) and copy filter (copy_factor 0.25):
copies, pieces and rejected (copies + pieces + empty) as fractions of the draws. With
`--features K`, the shape features (mesh resolution 48) of the first K delivered clones against
the parents': signed mean and std errors (%) and the KS p-value. Usage:

    python experiments/small_data/measure.py RUN_DIR [RUN_DIR ...] [--count 300] [--seed 0] [--features 0] [--resolution 48] [--out F.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from mbgen.config import PriorCheckConfig
from mbgen.generate import check_solids, decode_latents, draw_clone_factors, reject_copies
from mbgen.latent_prior import sample_prior
from mbgen.vae.train import load_model


def latent_usage(mu, logvar, pc: PriorCheckConfig = PriorCheckConfig()) -> dict:
    """Active units, per-grain KL (nats) and the prior check's collapse flag (mbgen.prior.check_prior)."""
    kl_units = (0.5 * (mu**2 + np.exp(logvar) - 1 - logvar)).mean(axis=0)
    active = int((mu.var(axis=0) > pc.active_threshold).sum())
    collapse = bool(active < pc.collapse_fraction * mu.shape[1] or np.all(kl_units < pc.collapse_kl))
    return {"active_units": active, "dims": int(mu.shape[1]), "kl_per_grain": float(kl_units.sum()), "collapse": collapse}


def measure(run_dir: Path, *, count: int, seed: int, copy_factor: float = 0.25):
    """(result dict, the delivered clones' descriptors) of one run folder."""
    model_dir = Path(run_dir) / "train" / "model"
    model, st, config = load_model(model_dir)
    with np.load(model_dir / "latents.npz") as z:
        mu, logvar, parents = z["mu"], z["logvar"], z["desc"]
    out = {"run": str(run_dir), **latent_usage(mu, logvar)}
    key = jax.random.key(seed)
    z = sample_prior(key, count, mu.shape[1], kind="standard")
    r, c = draw_clone_factors(st, jax.random.fold_in(key, 1), z, kind="independent")
    d = decode_latents(model, st, z, r, c)
    ok, why, _ = check_solids(d, resolution=24, coarse=16, fine=64, max_pieces=1)
    copy = reject_copies(d[ok], parents, copy_factor) if ok.any() else np.zeros(0, bool)
    out.update({"drawn": count, "valid": int(ok.sum()), "copies": int(copy.sum()), **why,
                "copies_of_drawn": float(copy.sum() / count), "pieces_of_drawn": float(why.get("pieces", 0) / count),
                "rejected_of_drawn": float((count - ok.sum() + copy.sum()) / count)})
    return out, d[ok][~copy]


def feature_errors(run_dir: Path, delivered, k: int, *, resolution: int = 48, workers: int = 1) -> dict:
    """Signed mean / std errors (%) and KS p of the first k delivered clones' features against the parents'."""
    import pandas as pd
    from scipy import stats

    from mbgen.features import FEATURES, shape_features_many
    from mbgen.metaball import AvatarSet

    with np.load(Path(run_dir) / "train" / "model" / "latents.npz") as z:
        parents = z["desc"]
    units = AvatarSet.load(Path(run_dir) / "serialize" / "avatars.npz").units
    items = list(AvatarSet.from_descriptors(parents, units=units)) + list(AvatarSet.from_descriptors(delivered[:k], units=units))
    table = shape_features_many(items, errors="nan", resolution=resolution, workers=workers)
    pf, df = table.iloc[: len(parents)], table.iloc[len(parents):]
    rows = {}
    for key in FEATURES:
        p, g = pf[key].dropna().to_numpy(), df[key].dropna().to_numpy()
        rows[key] = {"mean": 100 * (g.mean() - p.mean()) / abs(p.mean()),
                     "std": 100 * (g.std(ddof=1) - p.std(ddof=1)) / p.std(ddof=1),
                     "ks_p": float(stats.ks_2samp(p, g).pvalue)}
    return {"n": int(len(df)), "errors": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dirs", type=Path, nargs="+")
    ap.add_argument("--count", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--copy-factor", type=float, default=0.25)
    ap.add_argument("--features", type=int, default=0, help="measure the features of this many delivered clones (0: none)")
    ap.add_argument("--resolution", type=int, default=48, help="mesh resolution of the features (evaluate's 48)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    results = []
    for run in args.run_dirs:
        res, delivered = measure(run, count=args.count, seed=args.seed, copy_factor=args.copy_factor)
        if args.features:
            res["features"] = feature_errors(run, delivered, args.features, resolution=args.resolution)
        print(json.dumps({k: v for k, v in res.items() if k != "features"}), flush=True)
        results.append(res)
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
