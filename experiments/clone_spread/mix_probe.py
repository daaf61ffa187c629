"""The best a decoder trained to interpolate could give: parents mixed in descriptor space, no decoder.

    python experiments/clone_spread/mix_probe.py RUN [RUN ...] [--draws 600] [--keep 300] [--seeds 0 1 2]

RUN is a run folder with serialize/avatars.npz (no trained model needed). The parents are prepared as
the train stage prepares them (`Standardizer.fit` / `prepare` with the defaults: principal frame, unit
reach, control points matched to a common template, so slot i is one region of every grain). A mix
draws parent i uniform, a partner j != i uniform and t = s u, u ~ U(a, b), s = +1 (towards j) with
probability p = (1 + E[u^2] / E[u]) / 2, else -1 (the construction of pairs_probe.py: E[t^2] = E[t], so
the mixes keep the parents' mean and covariance of anything linear in the descriptors); the mix is
x_i + t (x_j - x_i), its log reach log r_i + t (log r_j - log r_i), negative weights clipped. Every
mix goes through generation's validity check and copy filter (copy factor 0.25); the first `--keep`
kept are measured with the evaluate stage's features against the parents' (measured the same way).

If these mixes keep the parents' feature distributions and are not copies, a decoder taught to
interpolate (a mixup term in training) could aim at them; if they do not, no such decoder can.
Printed per row: pieces and copies as % of draws, then per feature "mean error / std error (KS p)";
with several seeds, mean +- sd over them.
"""

import argparse
from pathlib import Path

import numpy as np
from scipy import stats

from mbgen.features import shape_features_many
from mbgen.generate import check_solids, clip_negative_weights, reject_copies
from mbgen.metaball import AvatarSet, reach
from mbgen.vae.data import Standardizer, orient_descriptors, scale_avatars

FEATURES = ["A", "V", "CSF", "Dn", "Ds", "Dns", "phi", "C"]
COPY_FACTOR = 0.25  # evaluate.novelty.copy_factor


def mixes(x, log_r, count: int, a: float, b: float, seed: int):
    """`count` mixes of the prepared parents x (N, n, 4) at unit reach: physical descriptors (count, n, 4)."""
    rng = np.random.default_rng(seed)
    n = len(x)
    i = rng.integers(0, n, count)
    j = (i + rng.integers(1, n, count)) % n
    u = rng.uniform(a, b, count)
    eu, eu2 = (a + b) / 2, (a * a + a * b + b * b) / 3
    t = np.where(rng.random(count) < (1 + eu2 / eu) / 2, u, -u)
    m = x[i] + t[:, None, None] * (x[j] - x[i])
    lr = log_r[i] + t * (log_r[j] - log_r[i])
    return clip_negative_weights(scale_avatars(m, np.exp(lr)))


def cells(f, pf):
    out = []
    for k in FEATURES:
        x, ref = np.asarray(f[k], float), np.asarray(pf[k], float)
        x = x[np.isfinite(x)]
        out.append((100 * (x.mean() / ref.mean() - 1), 100 * (x.std(ddof=1) / ref.std(ddof=1) - 1),
                    stats.ks_2samp(ref, x).pvalue))
    return np.array(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--draws", type=int, default=600)
    ap.add_argument("--keep", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--ranges", type=float, nargs="+", default=[0.1, 0.3, 0.25, 0.5, 0.35, 0.65])
    args = ap.parse_args()
    for run in args.runs:
        parents = AvatarSet.load(run / "serialize" / "avatars.npz").physical()
        desc = parents.vectors().reshape(len(parents), -1, 4)
        oriented = orient_descriptors(desc)
        st = Standardizer.fit(oriented, size="factored", slots="matched")
        x, r = st.prepare(oriented)
        pf = shape_features_many(parents, workers=1, errors="nan")
        print(f"\n{run} ({len(desc)} parents); seeds {args.seeds}\n")
        print("| mix | pieces % | copies % | " + " | ".join(FEATURES) + " |")
        print("|---" * (3 + len(FEATURES)) + "|")
        rs = args.ranges
        for a, b in zip(rs[::2], rs[1::2]):
            per, pieces, copies = [], [], []
            for seed in args.seeds:
                d = mixes(x, np.log(r), args.draws, a, b, seed)
                ok, _, _ = check_solids(d)
                copy = reject_copies(d[ok], desc, COPY_FACTOR)
                kept = np.flatnonzero(ok)[~copy][: args.keep]
                f = shape_features_many(AvatarSet.from_descriptors(d[kept]), workers=1, errors="nan")
                per.append(cells(f, pf))
                pieces.append(100 * (1 - ok.mean()))
                copies.append(100 * copy.sum() / len(ok))
            P = np.array(per)

            def ms(v, fmt="+.1f"):
                return f"{np.mean(v):{fmt}}" + (f" ± {np.std(v, ddof=1):.1f}" if len(v) > 1 else "")

            row = [f"{ms(P[:, q, 0])} / {ms(P[:, q, 1])} ({np.mean(P[:, q, 2]):.2f})" for q in range(len(FEATURES))]
            print(f"| u ~ U({a:g}, {b:g}) | {ms(pieces, '.1f')} | {ms(copies, '.1f')} | " + " | ".join(row) + " |",
                  flush=True)


if __name__ == "__main__":
    main()
