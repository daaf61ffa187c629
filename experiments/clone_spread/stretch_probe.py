"""Clones stretched to the aspects they were drawn with: does the CSF / D_ns spread come back?

    python experiments/clone_spread/stretch_probe.py RUN [RUN ...] [--draws 600] [--fractions 1 0.5]

RUN: a finished run folder of a conditional model (serialize/avatars.npz, train/model,
evaluate/features_parents.csv). Clones are drawn as the generate stage draws them by default
(`generate.prior=aggregate prior_scale=2 factors=smoothed factor_jitter=0.5`, `draw_clones`), then
each decoded clone's control points are stretched along its own principal axes so that its aspect
ratios (`principal_aspects`) are the ones it was drawn with (the weights k are kept), and both sets
go through generation's validity check and copy filter. The decoder follows its aspects with a
gain below 1 off the parents' posteriors (aspects_follow.py: the decoded aspects spread 13-15 %
less than the drawn ones); the stretch removes that shortfall after decoding.
Prints per feature the signed error of the kept clones' mean and std against the parents' (%).
"""
import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from mbgen.features import FEATURES, shape_features_many
from mbgen.generate import check_solids, reject_copies
from mbgen.metaball import AvatarSet, control_point_spread
from mbgen.vae.data import principal_aspects
from roundness import COPY_FACTOR, Run, draw_clones


def stretch_to_aspects(desc, target, fraction: float = 1.0):
    """desc (N, n, 4) with each avatar's centres scaled along its 2nd and 3rd principal axes about
    its weighted centroid so that `principal_aspects` gives `target` (N, 2) (with `fraction` < 1,
    that part of the way in log aspect); k unchanged."""
    desc = np.array(desc, np.float64)
    d, cov = control_point_spread(desc[..., 0], desc[..., 1:])
    _, vecs = np.linalg.eigh(cov)
    axes = vecs[..., ::-1]  # largest spread first, as principal_aspects orders them
    y = np.einsum("nij,njk->nik", d, axes)
    gain = np.exp(fraction * (np.asarray(target, np.float64) - principal_aspects(desc)))  # (N, 2)
    y[..., 1:] *= gain[:, None, :]
    centroid = desc[..., 1:] - d
    desc[..., 1:] = centroid + np.einsum("nik,njk->nij", y, axes)
    return desc.astype(np.float32)


def errors(f: pd.DataFrame, pf: pd.DataFrame) -> dict:
    return {k: (100 * (f[k].mean() / pf[k].mean() - 1), 100 * (f[k].std() / pf[k].std() - 1)) for k in FEATURES}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--draws", type=int, default=600)
    ap.add_argument("--fractions", type=float, nargs="+", default=[1.0], help="parts of the way to stretch")
    args = ap.parse_args()
    print("| run | set | kept of draws | " + " | ".join(FEATURES) + " | decoded aspect std err |")
    print("|---|---|---|" + "---|" * (len(FEATURES) + 1))
    for run in args.runs:
        r = Run.load(run)
        pf = pd.read_csv(run / "evaluate" / "features_parents.csv", index_col=0)
        pa = principal_aspects(r.desc)
        d, cond, _, _ = draw_clones(r, args.draws, "aggregate", 2.0, "smoothed", 0.5)
        target = cond.astype(np.float64) * r.st._cond_scale() + r.st.cond_mean
        sets = [("as decoded", d)] + [(f"stretched x{q:g}", stretch_to_aspects(d, target, q)) for q in args.fractions]
        for name, desc in sets:
            ok, _, _ = check_solids(desc)
            keep = np.flatnonzero(ok)[~reject_copies(desc[ok], r.desc, COPY_FACTOR)]
            f = shape_features_many(AvatarSet.from_descriptors(desc[keep]), workers=2, errors="nan")
            e = errors(f, pf)
            a = principal_aspects(desc[keep])
            aspect = ", ".join(f"{100 * (a[:, i].std() / pa[:, i].std() - 1):+.1f}" for i in range(2))
            print(f"| {run.name} | {name} | {len(keep)} / {args.draws} | "
                  + " | ".join(f"{m:+.1f} / {s:+.1f}" for m, s in e.values()) + f" | {aspect} |", flush=True)


if __name__ == "__main__":
    main()
