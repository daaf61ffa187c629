"""Clones drawn on the lines between two parents' latents, against generation's default draw, on trained runs.

    python experiments/clone_spread/pairs_probe.py RUN [RUN ...] [--draws 600] [--keep 300]

Each RUN is a finished run folder (serialize/avatars.npz, train/model, evaluate/features_parents.csv).
Per run and per draw, `--draws` clones are decoded, checked (`check_solids`, as generate) and filtered
for copies (`reject_copies`, copy factor 0.25); the first `--keep` kept are measured
(`shape_features_many`, the evaluate stage's features) against the parents' own table. Draws:

* ``default``: generation's default, z ~ aggregate posterior x2, factors smoothed (jitter 0.5);
* ``pairs a-b``: parent i uniform, partner j != i uniform, t = s u with u ~ U(a, b) and sign s = +1
  (towards j) with probability p = (1 + E[u^2] / E[u]) / 2, else -1 (away from j); z = mu_i + t (mu_j - mu_i),
  and the factors (log reach, aspects) the same: f_i + t (f_j - f_i). E[t^2] = E[t] makes the draw's
  mean and covariance those of the parents exactly, for z and f alike (Cov = S [1 + (2E[t^2] - 2E[t]) N / (N-1)]
  for pairs drawn without replacement), so the spread of anything linear in (z, f) is kept while no
  draw sits on a parent (|t| >= a).
* ``pairs a-b +sigma``: the same plus each picked parent's posterior noise sigma_i eps.

Printed per draw: pieces and copies as % of draws, then per feature "mean error / std error (KS p)".
"""

import argparse
import sys
from pathlib import Path

import jax
import numpy as np
import pandas as pd
from scipy import stats

sys.path.insert(0, str(Path(__file__).parent))
from roundness import COPY_FACTOR, Run, draw_clones  # noqa: E402

from mbgen.features import shape_features_many  # noqa: E402
from mbgen.generate import check_solids, reject_copies  # noqa: E402
from mbgen.metaball import AvatarSet  # noqa: E402

FEATURES = ["A", "V", "CSF", "Dn", "Ds", "Dns", "phi", "C"]


def pair_draw(r: Run, count: int, a: float, b: float, noise: float, seed: int = 1):
    rng = np.random.default_rng(seed)
    n = len(r.mu)
    i = rng.integers(0, n, count)
    j = (i + rng.integers(1, n, count)) % n
    u = rng.uniform(a, b, count)
    eu, eu2 = (a + b) / 2, (a * a + a * b + b * b) / 3
    p = (1 + eu2 / eu) / 2
    t = np.where(rng.random(count) < p, u, -u)
    z = r.mu[i] + t[:, None] * (r.mu[j] - r.mu[i])
    if noise:
        z = z + noise * np.exp(0.5 * r.logvar[i]) * rng.standard_normal(z.shape)
    f = r.factors()
    d = r.decode(z, f[i] + t[:, None] * (f[j] - f[i]))
    ok, _, _ = check_solids(d)
    return d, ok, reject_copies(d[ok], r.desc, COPY_FACTOR)


def report(name, d, ok, copy, pf, keep):
    kept = np.flatnonzero(ok)[~copy]
    f = shape_features_many(AvatarSet.from_descriptors(d[kept][:keep]), workers=1, errors="nan")
    cells = []
    for k in FEATURES:
        x, ref = np.asarray(f[k], float), np.asarray(pf[k], float)
        x = x[np.isfinite(x)]
        me = 100 * (x.mean() / ref.mean() - 1)
        se = 100 * (x.std(ddof=1) / ref.std(ddof=1) - 1)
        cells.append(f"{me:+.1f} / {se:+.1f} ({stats.ks_2samp(ref, x).pvalue:.2f})")
    m = len(ok)
    print(f"| {name} | {100 * (1 - ok.mean()):.1f} | {100 * copy.sum() / m:.1f} | " + " | ".join(cells) + " |", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--draws", type=int, default=600)
    ap.add_argument("--keep", type=int, default=300)
    ap.add_argument("--ranges", type=float, nargs="+", default=[0.25, 0.5, 0.35, 0.65])
    args = ap.parse_args()
    for run in args.runs:
        r = Run.load(run)
        pf = pd.read_csv(run / "evaluate" / "features_parents.csv")
        print(f"\n{run} ({len(r.desc)} parents)\n")
        print("| draw | pieces % | copies % | " + " | ".join(FEATURES) + " |")
        print("|---" * (3 + len(FEATURES)) + "|")
        d, _, ok, copy = draw_clones(r, args.draws, "aggregate", 2.0, "smoothed", 0.5)
        report("default", d, ok, copy, pf, args.keep)
        rs = args.ranges
        for a, b in zip(rs[::2], rs[1::2]):
            for noise in (0.0, 1.0):
                d, ok, copy = pair_draw(r, args.draws, a, b, noise)
                report(f"pairs {a:g}-{b:g}" + (" +sigma" if noise else ""), d, ok, copy, pf, args.keep)


if __name__ == "__main__":
    main()
