"""Whole-grain recovery on synthetic packings of each population: ours (the default) vs the previous pipeline.

    PYTHONPATH=src python experiments/segment/whole.py --kinds ottawa,rod,plate,shell --seeds 0,1

Each volume is made by mbgen.synth.volume.make_volume with its population's `volume` knobs (rod,
plate, shell: 160³ at 10 µm; Ottawa: the README's 128³ at 19 µm with 160 grains offered) and
cached under --cache. Scores (mbgen.segment.segmentation_scores) compare the true labels with the
kept grains restricted to the thresholded solid (a filled hollow grain is compared on its solid).
Prints one JSON line per (kind, seed, method): score_* are the scores, the rest the report.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from mbgen.segment import segment_volume, segmentation_scores
from mbgen.synth.volume import make_volume

# the previous pipeline: peak_local_max markers 0.28 × 503 µm apart (experiments/segment/README.md),
# no merge, no pore filling, no fragment check
PREVIOUS = dict(markers="peak_local_max", min_distance=0.28 * 503.0, merge=False, fill_pores=False,
                drop_fragments=False, border_ratio=1.0)
OTTAWA = dict(count=160, shape=[128, 128, 128], voxel_size=19.0)


def volume(kind, seed, count, cache: Path):
    path = cache / f"{kind}_{seed}.npz"
    if path.exists():
        d = np.load(path)
        return d["vol"], d["truth"], float(d["voxel_size"])
    if kind == "ottawa":
        vol, truth, info = make_volume("ottawa", OTTAWA["count"], seed=seed, shape=OTTAWA["shape"],
                                       voxel_size=OTTAWA["voxel_size"], margin=3)
    else:
        vol, truth, info = make_volume(kind, count, seed=seed, margin=3)
    np.savez_compressed(path, vol=vol, truth=truth, voxel_size=info["voxel_size"])
    return vol, truth, float(info["voxel_size"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kinds", default="ottawa,rod,plate,shell")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--count", type=int, default=40, help="grains offered to the packing (rod, plate, shell)")
    ap.add_argument("--cache", default="/tmp/mbgen_segment_volumes")
    args = ap.parse_args()
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    for kind in args.kinds.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            t = time.time()
            vol, truth, h = volume(kind, seed, args.count, cache)
            t_synth = time.time() - t
            for method, opts in (("ours", {}), ("previous", PREVIOUS)):
                t = time.time()
                res = segment_volume(vol, voxel_size=h, denoise="gaussian", **opts)
                sec = time.time() - t
                solid = ndimage.gaussian_filter(vol.astype(np.float32), 1.0) > res.report["threshold"]
                scores = segmentation_scores(truth, res.labels * solid)
                print(json.dumps({"kind": kind, "seed": seed, "method": method, "shape": list(vol.shape),
                                  "voxel_size": h, "synth_s": round(t_synth, 1), "segment_s": round(sec, 1),
                                  **{f"score_{k}": round(v, 4) for k, v in scores.items()},
                                  **{k: round(float(v), 3) for k, v in res.report.items()}}), flush=True)


if __name__ == "__main__":
    main()
