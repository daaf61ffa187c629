"""Clones chosen from a pool towards the parents' aspects (and sphericity): does the CSF / D_ns spread come back?

    python experiments/clone_spread/resample_probe.py RUN [RUN ...] [--draws 600] [--pool 3]

RUN: a finished run folder of a conditional model (serialize/avatars.npz, train/model,
evaluate/features_parents.csv). Clones are drawn as the generate stage draws them by default
(`generate.prior=aggregate prior_scale=2 factors=smoothed factor_jitter=0.5`, `draw_clones`) and
put through generation's validity check and copy filter. The decoder follows the aspects it is
given with a gain below 1 off the parents' posteriors (aspects_follow.py: the decoded aspects
spread 13-15 % less than the drawn ones), so the kept clones' descriptors s (the decoded
control points' aspect ratios, `principal_aspects`, and with `+ phi` their sphericity) are
narrower than the parents'. Stretching each clone onto its drawn aspects (stretch_probe.py) made
shapes the decoder does not make and widened φ and C by 17-38 %; here no clone is changed.
A pool of `--pool` × `--draws` draws is made and `n` of its kept clones are chosen, none twice,
n being the number the first `--draws` draws keep (the `as drawn` row), in two ways:

* resampled: with probabilities ∝ the density ratio w(s) = N(s; μ_parents, Σ_parents) /
  N(s; μ_pool, Σ_pool) of two normals fitted to the parents' and the pool's s (Gumbel top-n); the
  effective sample size (Σw)² / Σw² of the weights over the pool is printed;
* matched: n targets drawn from the parents' normal, each given its own pool clone by the
  least-cost assignment (`mbgen.generate.match_descriptors`; generation's `select_matched` does this with `+ phi`).

Prints per feature the signed error of the clones' mean and std against the parents' (%) and the
KS p-values under 0.05.

Since 2026-12-24 night `selection_descriptors` gives the mesh's aspect ratios, φ and log V, and
`match_descriptors` draws its targets around the parents (jitter 0.5) by default, so this script's
"aspects" columns are the mesh's and its "+ size" variant matches log V beside log reach; the figures
in clone_spread's "Clones chosen from a pool" came from it at commit 560a4a2 (control points' aspects,
a normal target).
"""
import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from mbgen.features import FEATURES, shape_features_many
from mbgen.generate import match_descriptors, selection_descriptors
from mbgen.metaball import AvatarSet, reach
from roundness import Run, draw_clones
from run import signed_table


def log_ratio(s, target, pool) -> np.ndarray:
    """log N(s; target's mean and covariance) − log N(s; pool's), (N,)."""
    def logpdf(x, ref):
        return stats.multivariate_normal(ref.mean(0), np.cov(ref, rowvar=False), allow_singular=True).logpdf(x)
    return logpdf(s, target) - logpdf(s, pool)


def choose(log_w, n: int, seed: int) -> np.ndarray:
    """n indices drawn without replacement with probabilities ∝ exp(log_w) (Gumbel top-n)."""
    g = np.random.default_rng(seed).gumbel(size=len(log_w))
    return np.argsort(-(log_w + g))[:n]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--draws", type=int, default=600)
    ap.add_argument("--pool", type=float, default=3.0, help="pool of draws, in units of --draws")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print("| run | set | clones | ESS / pool | " + " | ".join(FEATURES) + " | KS p < 0.05 |")
    print("|---|---|---|---|" + "---|" * (len(FEATURES) + 1))
    for run in args.runs:
        r = Run.load(run)
        pf = pd.read_csv(run / "evaluate" / "features_parents.csv", index_col=0)
        pool = int(round(args.pool * args.draws))
        d, _, ok, copy = draw_clones(r, pool, "aggregate", 2.0, "smoothed", 0.5)
        drawn_at = np.flatnonzero(ok)[~copy]  # the pool's kept clones, by draw index
        kept = d[drawn_at]
        n = int((drawn_at < args.draws).sum())
        sets = [("as drawn", np.arange(n), np.nan)]
        # aspects, φ and log reach of the pool and the parents, measured once; the variants take columns
        # (sizes come with the parent a clone was drawn around, so a choice by shape alone also chooses sizes)
        s_all, sp_all = ([selection_descriptors(d), np.log(reach(np.asarray(d)[..., 0]))[:, None]] for d in (kept, r.desc))
        s_all, sp_all = np.concatenate(s_all, 1), np.concatenate(sp_all, 1)
        for tag, cols in (("aspects", [0, 1]), ("aspects + phi", [0, 1, 2])):
            s, sp = s_all[:, cols], sp_all[:, cols]
            lw = log_ratio(s, sp, s)
            w = np.exp(lw - lw.max())
            ess = w.sum() ** 2 / (w ** 2).sum() / len(w)
            sets.append((f"resampled, {tag}", choose(lw, n, seed=0), ess))
            sets.append((f"matched, {tag}", match_descriptors(s, sp, n, seed=0), np.nan))
        sets.append(("matched, aspects + phi + size", match_descriptors(s_all, sp_all, n, seed=0), np.nan))
        for name, idx, ess in sets:
            f = shape_features_many(AvatarSet.from_descriptors(kept[idx]), workers=args.workers, errors="nan")
            e = signed_table(pf, f)
            rejects = ", ".join(f"{k} {v['ks_p']:.2g}" for k, v in e.items() if v["ks_p"] < 0.05) or "none"
            print(f"| {run.name} | {name} | {len(idx)} of {len(kept)} kept ({pool} drawn) | "
                  + ("" if np.isnan(ess) else f"{ess:.2f}") + " | "
                  + " | ".join(f"{v['mean']:+.1f} / {v['std']:+.1f}" for v in e.values()) + f" | {rejects} |", flush=True)


if __name__ == "__main__":
    main()
