"""How far from every parent the decodes on the line between two parents' latents lie, against the same
line in descriptor space.

    python experiments/clone_spread/line_scan.py RUN [--pairs 12]

For `--pairs` random parent pairs (i, j) of a finished run, z = mu_i + t (mu_j - mu_i) with the factors
(log reach, aspects) alike, t from -0.5 to 1.5, is decoded; each decode's nearest-parent shape distance
(`mbgen.compare.nearest_shapes`, size ignored, as generation's copy filter) is divided by the parents'
median nearest-other-parent distance, so a value under 0.25 (copy_factor) is a copy. Printed per t: the
median over the pairs and the share of copies; then, for comparison, the same for the straight line
between the two parents' oriented descriptors (`orient_descriptors`, no decoder; k < 0 -> 0).
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from roundness import COPY_FACTOR, Run  # noqa: E402

from mbgen.compare import nearest_shapes  # noqa: E402
from mbgen.generate import clip_negative_weights  # noqa: E402
from mbgen.metaball import AvatarSet  # noqa: E402
from mbgen.vae.data import orient_descriptors  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--pairs", type=int, default=12)
    args = ap.parse_args()
    r = Run.load(args.run)
    n = len(r.mu)
    rng = np.random.default_rng(0)
    ts = np.linspace(-0.5, 1.5, 21)
    f = r.factors()
    parents = AvatarSet.from_descriptors(r.desc)
    oriented = orient_descriptors(r.desc)
    dec, lin = [], []
    for _ in range(args.pairs):
        i, j = rng.choice(n, 2, replace=False)
        z = r.mu[i] + ts[:, None] * (r.mu[j] - r.mu[i])
        fd = f[i] + ts[:, None] * (f[j] - f[i])
        d = r.decode(z, fd)
        dist, med = nearest_shapes(AvatarSet.from_descriptors(d), parents)
        dec.append(dist / med)
        line = clip_negative_weights(oriented[i] + ts[:, None, None] * (oriented[j] - oriented[i]))
        dist, med = nearest_shapes(AvatarSet.from_descriptors(line),
                                   parents)
        lin.append(dist / med)
    print(f"{args.run}: {n} parents, {args.pairs} pairs; nearest-parent distance / parents' median (copy < {COPY_FACTOR})\n")
    print("| t | " + " | ".join(f"{t:.1f}" for t in ts) + " |")
    print("|---" * (len(ts) + 1) + "|")
    for name, rows in [("decoded, median", dec), ("decoded, copies %", dec), ("descriptors, median", lin),
                       ("descriptors, copies %", lin)]:
        R = np.array(rows)
        cells = (np.median(R, 0).round(2) if "median" in name else (100 * np.mean(R < COPY_FACTOR, 0)).round(0))
        print(f"| {name} | " + " | ".join(f"{v:g}" for v in cells) + " |")


if __name__ == "__main__":
    main()
