"""Where do clones lose the parents' spread: the decoder, or the prior they are drawn from?

Decodes three latent sets from a trained run and compares each set's shape features with the
parents' (signed relative error of the mean and of the std, two-sample KS p):

* ``recon``     — z ~ q(z | x_i) of each parent, decoded at that parent's own reach and aspects:
                  what the decoder keeps of the parents (reconstruction with posterior noise);
* ``aggregate`` — z ~ the aggregate posterior (1/N) Σ_i q(z | x_i) (`generate.prior=aggregate`),
                  reach and aspects drawn as generation draws them;
* ``standard``  — z ~ N(0, I) (the paper's prior, `generate.prior=standard`), likewise;
* ``standard conditional`` — the same z, reach and aspects drawn from their Gaussian conditional
                  on z (`generate.factors=conditional`, ridge `--ridges`);
* ``aggregate parent jJ`` — the aggregate set's z, with the picked parent's own reach and aspects
                  plus J x their std (`generate.factors=parent`, `--jitters`);
* ``aggregate conditional`` — the aggregate set's z, reach and aspects from their conditional on z.

Every set passes generation's validity check (`mbgen.generate.check_solids`); each is also
measured after generation's copy filter, as delivered, and the copy rate is reported. Usage (the run folder needs serialize/ and train/):

    python experiments/clone_spread/run.py RUN_DIR [--count 300] [--seeds 0 1 2] [--scales 1.0 1.5]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np
import pandas as pd
from scipy import stats

from mbgen.features import FEATURES, shape_features_many
from mbgen.generate import check_solids, decode_latents, draw_clone_factors, reject_copies, sample_factors, sized
from mbgen.latent_prior import fit_conditional, sample_prior
from mbgen.metaball import AvatarSet
from mbgen.vae.train import load_model


def latent_sets(model_dir: Path, count: int, seed: int, scales, *, ridges=(0.0,), jitters=(0.25,)) -> dict[str, np.ndarray]:
    """Decoded descriptors (count, n, 4) of each latent set, and the parents' saved descriptors."""
    model, st, _ = load_model(model_dir)
    with np.load(model_dir / "latents.npz") as z:
        mu, logvar, reach, cond, parents = z["mu"], z["logvar"], z["reach"], z["cond"], z["desc"]
    key = jax.random.key(seed)
    k_rec, k_std, k_agg = jax.random.split(key, 3)
    cond_or_none = (lambda c: c if st.condition_dim else None)
    # each parent the same number of times, with its own posterior noise, size and aspects
    pick = np.arange(count) % len(mu)
    eps = np.asarray(jax.random.normal(k_rec, (count, mu.shape[1])))
    z_rec = mu[pick] + np.exp(0.5 * logvar[pick]) * eps
    out = {"parents": parents,
           "recon": decode_latents(model, st, z_rec, sized(st, np.log(reach[pick])), cond_or_none(cond[pick]))}
    joint = dict(mu=mu, logvar=logvar, log_reach=np.log(reach), cond=cond)
    z_std = sample_prior(k_std, count, mu.shape[1], kind="standard")
    out["standard"] = decode_latents(model, st, z_std, *sample_factors(st, k_std, count))
    # the same z, factors drawn jointly with it (generate.factors=conditional, generate.factor_ridge)
    for lam in ridges:
        name = "standard conditional" + (f" ridge {lam:g}" if lam else "")
        out[name] = decode_latents(model, st, z_std, *draw_clone_factors(st, k_std, z_std, kind="conditional",
                                                                         ridge=lam, prior="standard", **joint))
    for s in scales:
        z_agg, pk = sample_prior(k_agg, count, mu.shape[1], kind="aggregate", mu=mu, logvar=logvar, scale=s,
                                 with_pick=True)
        tag = f"aggregate x{s:g}" if s != 1 else "aggregate"
        out[tag] = decode_latents(model, st, z_agg, *sample_factors(st, k_agg, count))
        # the picked parent's own factors plus a jitter (generate.factors=parent, generate.factor_jitter)
        for jit in jitters:
            out[f"{tag} parent j{jit:g}"] = decode_latents(
                model, st, z_agg, *draw_clone_factors(st, k_agg, z_agg, kind="parent", pick=pk, jitter=jit, prior="aggregate",
                                                **joint))
        out[f"{tag} conditional"] = decode_latents(model, st, z_agg, *draw_clone_factors(
            st, k_agg, z_agg, kind="conditional", ridge=ridges[0], prior="aggregate", **joint))
    return out


def conditional_fit(model_dir: Path, ridges) -> dict:
    """How much of each factor's parents' variance z explains in the conditional draw (1 − resid var / var)."""
    with np.load(model_dir / "latents.npz") as z:
        mu, logvar, reach, cond = z["mu"], z["logvar"], z["reach"], z["cond"]
    f = np.concatenate([np.log(reach)[:, None], cond], axis=1)
    out = {}
    for lam in ridges:
        *_, resid = fit_conditional(mu, logvar, f, ridge=lam)
        out[f"{lam:g}"] = (1 - np.diag(resid) / f.var(axis=0)).tolist()
    return out


def signed_table(pf: pd.DataFrame, df: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Per feature: signed relative error of mean and std (%), and the KS p-value against the parents."""
    rows = {}
    for key in FEATURES:
        p, g = pf[key].dropna().to_numpy(), df[key].dropna().to_numpy()
        if len(g) < 2:
            rows[key] = {"mean": np.nan, "std": np.nan, "ks_p": np.nan}
            continue
        rows[key] = {"mean": 100 * (g.mean() - p.mean()) / abs(p.mean()),
                     "std": 100 * (g.std(ddof=1) - p.std(ddof=1)) / p.std(ddof=1),
                     "ks_p": float(stats.ks_2samp(p, g).pvalue)}
    return rows


def diagnose(run_dir: Path, *, count: int, seed: int, scales, resolution: int, workers: int, copy_factor: float,
             validate: dict, ridges=(0.0,), jitters=(0.25,)) -> dict:
    sets = latent_sets(run_dir / "train" / "model", count, seed, scales, ridges=ridges, jitters=jitters)
    parents = sets.pop("parents")
    units = AvatarSet.load(run_dir / "serialize" / "avatars.npz").units
    pops, info, novel = {}, {}, {}
    for name, d in sets.items():
        ok, why, _ = check_solids(d, **validate)
        copy = reject_copies(d[ok], parents, copy_factor) if ok.any() else np.zeros(0, bool)
        info[name] = {"drawn": len(d), "valid": int(ok.sum()), "copies": int(copy.sum()),
                      "copy_rate": float(copy.sum() / max(ok.sum(), 1)), **why}
        pops[name], novel[name] = d[ok], ~copy
    everyone = {"parents": parents, **pops}
    items, spans = [], {}
    for name, d in everyone.items():
        av = AvatarSet.from_descriptors(d, units=units)
        spans[name] = slice(len(items), len(items) + len(av))
        items += list(av)
    table = shape_features_many(items, errors="nan", resolution=resolution, workers=workers)
    feats = {name: table.iloc[sl] for name, sl in spans.items()}
    # as generation delivers them: the valid draws that are not copies of a parent's shape (for
    # recon: a parent's posterior with its own size and aspects, drawn jointly, copies removed)
    for name in sets:
        feats[f"{name} delivered"] = feats[name][novel[name]]
    return {"info": info, "n": {k: len(v) for k, v in feats.items()},
            "conditional_r2": conditional_fit(run_dir / "train" / "model", ridges),
            "errors": {name: signed_table(feats["parents"], df) for name, df in feats.items() if name != "parents"}}


def markdown(results: dict, title: str) -> str:
    """Mean ± sd over seeds of each set's signed errors; KS p as the median over seeds."""
    seeds = list(results)
    names = list(results[seeds[0]]["errors"])
    lines = [f"### {title}", "", "| feature | " + " | ".join(f"{n}: mean % / std % / KS p" for n in names) + " |",
             "|---|" + "---|" * len(names)]
    for key in FEATURES:
        cells = [key]
        for n in names:
            vals = {s: [results[sd]["errors"][n][key][s] for sd in seeds] for s in ("mean", "std", "ks_p")}
            pm = (lambda v: f"{np.mean(v):+.1f} ± {np.std(v, ddof=1):.1f}" if len(v) > 1 else f"{v[0]:+.1f}")
            cells.append(f"{pm(vals['mean'])} / {pm(vals['std'])} / {np.median(vals['ks_p']):.2g}")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| set | drawn | valid | copies (of valid) | delivered |", "|---|---|---|---|---|"]
    for n in results[seeds[0]]["info"]:
        inf = [results[s]["info"][n] for s in seeds]
        mean = lambda key: np.mean([i[key] for i in inf])
        sd = lambda key: np.std([i[key] for i in inf], ddof=1) if len(inf) > 1 else 0.0
        lines.append(f"| {n} | {mean('drawn'):.0f} | {mean('valid'):.0f} | {100 * mean('copy_rate'):.1f} ± "
                     f"{100 * sd('copy_rate'):.1f} % | {mean('valid') - mean('copies'):.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--count", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0])
    ap.add_argument("--ridges", type=float, nargs="+", default=[0.0], help="generate.factor_ridge values")
    ap.add_argument("--jitters", type=float, nargs="+", default=[0.25], help="generate.factor_jitter values")
    ap.add_argument("--resolution", type=int, default=48)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--copy-factor", type=float, default=0.25)
    ap.add_argument("--check", type=int, nargs=3, default=[24, 16, 64], metavar=("RES", "COARSE", "FINE"))
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    validate = dict(resolution=args.check[0], coarse=args.check[1], fine=args.check[2], max_pieces=1)
    results = {s: diagnose(args.run_dir, count=args.count, seed=s, scales=args.scales, resolution=args.resolution,
                           workers=args.workers, copy_factor=args.copy_factor, validate=validate,
                           ridges=args.ridges, jitters=args.jitters) for s in args.seeds}
    if args.out:
        args.out.write_text(json.dumps(results, indent=1, default=float))
    print(markdown(results, f"{args.run_dir.name}: {args.count} draws per set, seeds {args.seeds}"))
    print("conditional draw, share of each factor's variance explained by z (log reach, aspects):",
          results[args.seeds[0]]["conditional_r2"])
    return results


if __name__ == "__main__":
    main()
