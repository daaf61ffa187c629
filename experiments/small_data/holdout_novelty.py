"""What a genuinely new grain scores in the novelty check: the shape NN ratio (`mbgen.compare.nearest_shapes`,
the median distance to the nearest parent at unit reach over the parents' median nearest-other-parent
distance) of held-out grains of the same population, beside the delivered clones' of study runs.

The Ottawa-like sets are nested (ottawa_10 = the first 10 grains of ottawa_100 = the first 100 of ottawa_290,
checked here on the serialized avatars), so ottawa_290's grains 100-289 are new grains to both smaller sets.

    python experiments/small_data/holdout_novelty.py --o290 RUN_290 --parents ottawa_10=RUN_10 ottawa_100=RUN_100 \
        --clones ottawa_10=RUN,RUN,RUN ottawa_100=RUN,RUN,RUN
"""
import argparse
from pathlib import Path

import numpy as np

from mbgen.compare import nearest_shapes
from mbgen.metaball import AvatarSet


def avatars(run) -> AvatarSet:
    return AvatarSet.load(Path(run) / "serialize" / "avatars.npz")


def ratios(generated: AvatarSet, parents: AvatarSet) -> np.ndarray:
    dist, median = nearest_shapes(generated, parents)
    return dist / median


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--o290", required=True, help="a run folder of ottawa_290 (its serialize/avatars.npz)")
    ap.add_argument("--parents", nargs="+", required=True, help="NAME=RUN: the smaller set's run folder")
    ap.add_argument("--clones", nargs="*", default=[], help="NAME=RUN,RUN,...: runs whose generate/clones.npz to score")
    args = ap.parse_args()
    big = avatars(args.o290)
    held = big.take(np.arange(100, len(big)))
    parents = dict(p.split("=", 1) for p in args.parents)
    print("| parents | scored | n | shape NN ratio, median | quartiles | below 0.25 (a copy) | median below 0.5 (flagged) |")
    print("|---|---|---|---|---|---|---|")
    for name, run in parents.items():
        p = avatars(run)
        nested = np.allclose(p.physical().centers, big.physical().centers[: len(p)])
        r = ratios(held, p)
        print(f"| {name} | ottawa_290 grains 100-{len(big) - 1} (new grains; nested: {nested}) | {len(r)} | {np.median(r):.3f} "
              f"| {np.quantile(r, 0.25):.3f}-{np.quantile(r, 0.75):.3f} | {(r < 0.25).mean():.3f} | {np.median(r) < 0.5} |")
    for spec in args.clones:
        name, runs = spec.split("=", 1)
        for run in runs.split(","):
            r = ratios(AvatarSet.load(Path(run) / "generate" / "clones.npz"), avatars(run))
            print(f"| {name} | clones of {Path(run).name} | {len(r)} | {np.median(r):.3f} "
                  f"| {np.quantile(r, 0.25):.3f}-{np.quantile(r, 0.75):.3f} | {(r < 0.25).mean():.3f} | {np.median(r) < 0.5} |")


if __name__ == "__main__":
    main()
