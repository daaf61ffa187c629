"""The parents' sphericity spread over serializer seeds: is it the stones' or the fit's?

    python experiments/fit_angular/parents_spread.py RUN_s0/serialize/avatars.npz RUN_s1/... [--grain 1]

Each file is a serialize stage's avatars (`mbgen data=cobble_20 'stages=[segment,serialize]' seed=S`).
Prints the avatars' mean and std of sphericity φ, circularity C and D_ns (the evaluate stage's shape
features, mesh resolution 48) and one grain's φ and C: if the std moves with the seed, the fit, not
the stones, sets the spread the clones are judged against.
"""

import argparse

from mbgen.features import shape_features_many
from mbgen.metaball import AvatarSet


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("avatars", nargs="+")
    ap.add_argument("--grain", default="1")
    args = ap.parse_args()
    print(f"| avatars | φ mean | φ std | C mean | C std | D_ns std | grain {args.grain}: φ | C |")
    print("|---|---|---|---|---|---|---|---|")
    for path in args.avatars:
        av = AvatarSet.load(path)
        f = shape_features_many(list(av), resolution=48, workers=1)
        i = list(av.names).index(args.grain)
        print(f"| {path} | {f['phi'].mean():.4f} | {f['phi'].std(ddof=1):.4f} | {f['C'].mean():.4f} | {f['C'].std(ddof=1):.4f} "
              f"| {f['Dns'].std(ddof=1):.4f} | {f['phi'].iloc[i]:.3f} | {f['C'].iloc[i]:.3f} |", flush=True)


if __name__ == "__main__":
    main()
