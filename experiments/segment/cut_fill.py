"""The cut-fill test of the merge: mean depth over saddle of the watershed cuts, within one grain and between two.

    PYTHONPATH=src python experiments/segment/cut_fill.py --volumes "shell:0,1,2,3,4,5,6,7,8;plate:0,1,2;rod:0,1,2;ottawa:0,1,2"

Uses whole.py's cached volumes (made if missing). For each volume, runs segment_volume with the
defaults and takes the watershed regions handed to the merge; every cut between two regions that
the saddle test and the depth guard would let merge (saddle ≥ merge_ratio × the thinner region's
depth; neither region more than merge_depth_ratio as deep as the other) is classed by the regions'
majority true grains (the filled truth, as in whole.py) as within one grain or between two, and
its fill (mean of the distance value over the cut's faces, the lower voxel of each face, over
the saddle) is summarised. Prints, per kind and class: the cuts, and the fill's 0 / 1 / 5 / 50 %
quantiles; then every between-grain cut; then how many cuts of each class a threshold would stop.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

import mbgen.segment.steps as steps
from mbgen.segment.regions import adjacency, label_max
from mbgen.segment.score import overlaps
from whole import filled, volume


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--volumes", default="shell:0,1,2,3,4,5,6,7,8;plate:0,1,2;rod:0,1,2;ottawa:0,1,2")
    ap.add_argument("--cache", default="/tmp/mbgen_segment_volumes")
    ap.add_argument("--merge-ratio", type=float, default=0.8)
    ap.add_argument("--depth-ratio", type=float, default=2.0)
    args = ap.parse_args()
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    seen = {}
    merge = steps.merge_regions

    def spy(labels, dist, *a, **k):
        seen["labels"], seen["dist"] = labels.copy(), dist.copy()
        return merge(labels, dist, *a, **k)

    steps.merge_regions = spy
    rows = []
    for item in args.volumes.split(";"):
        kind, seeds = item.split(":")
        for seed in map(int, seeds.split(",")):
            vol, truth, h = volume(kind, seed, 40, cache)
            full = filled(truth)
            steps.segment_volume(vol, voxel_size=h, denoise="gaussian")
            labels, dist = seen["labels"], seen["dist"]
            owner = overlaps(full, labels)[1:, :].argmax(axis=0) + 1
            pairs, faces, saddle, fill = adjacency(labels, dist, fill=True)
            peak = label_max(dist, labels)
            lo = np.minimum(peak[pairs[:, 0]], peak[pairs[:, 1]])
            hi = np.maximum(peak[pairs[:, 0]], peak[pairs[:, 1]])
            would = (saddle >= args.merge_ratio * lo) & (hi <= args.depth_ratio * lo)
            for k in np.flatnonzero(would):
                a, b = pairs[k]
                rows.append(dict(kind=kind, seed=seed, a=int(a), b=int(b), within=bool(owner[a] == owner[b]),
                                 grains=f"{owner[a]},{owner[b]}", faces=int(faces[k]), saddle=float(saddle[k]),
                                 fill=float(fill[k]), depths=f"{peak[a]:.2f},{peak[b]:.2f}"))
            print(f"{kind} seed {seed}: {int(would.sum())} cuts pass the saddle test and the depth guard", flush=True)
    d = pd.DataFrame(rows)
    print("\nkind | class | cuts | fill at quantile 0 / 0.01 / 0.05 / 0.5")
    for (kind, within), g in d.groupby(["kind", "within"], sort=False):
        q = np.quantile(g.fill, [0, 0.01, 0.05, 0.5])
        print(f"{kind} | {'within one grain' if within else 'between two'} | {len(g)} | " + " / ".join(f"{v:.3f}" for v in q))
    print("\nbetween-grain cuts:")
    print(d[~d.within].drop(columns="within").to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print("\nthreshold | within-grain cuts below it | between-grain cuts below it")
    for t in (0.10, 0.12, 0.15, 0.17, 0.20):
        print(f"{t:.2f} | {int(((d.fill < t) & d.within).sum())} of {int(d.within.sum())} | "
              f"{int(((d.fill < t) & ~d.within).sum())} of {int((~d.within).sum())}")


if __name__ == "__main__":
    main()
