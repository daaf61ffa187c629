"""Segment a synthesised packed Ottawa-like volume and count the grains recovered at IoU >= 0.9.

    PYTHONPATH=src python experiments/segment/recovery.py --count 120 --shape 128 --voxel-size 16
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from mbgen.segment import match_labels, segment_volume
from mbgen.synth.volume import make_volume


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=120, help="grains offered to the packing")
    ap.add_argument("--shape", type=int, default=128)
    ap.add_argument("--voxel-size", type=float, default=16.0)
    ap.add_argument("--margin", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-distance", type=float, default=None, help="µm (default 0.28 × 503 µm)")
    args = ap.parse_args()
    t0 = time.time()
    vol, truth, info = make_volume("ottawa", args.count, seed=args.seed, shape=[args.shape] * 3,
                                   voxel_size=args.voxel_size, margin=args.margin)
    t1 = time.time()
    # marker spacing ≈ a grain radius's worth of voxels (~ 0.28 of the 503 µm diameter)
    md = args.min_distance or 0.28 * 503.0
    res = segment_volume(vol, voxel_size=args.voxel_size, denoise="gaussian", markers="peak_local_max", min_distance=md)
    t2 = time.time()
    iou = match_labels(truth, res.labels)
    print(f"{platform.node()} {platform.machine()}; volume {vol.shape} {vol.dtype}, voxel {args.voxel_size} µm, seed {args.seed}")
    print(f"synthesise {t1 - t0:.1f} s, segment {t2 - t1:.1f} s; packing fraction {info['packing_fraction']:.3f}")
    print(f"true grains {int(truth.max())}, segmented {res.report['grains']} (found {res.report['grains_found']}, "
          f"dropped border {res.report['dropped_border']}, small {res.report['dropped_small']})")
    print(f"recovered at IoU >= 0.9: {(iou >= 0.9).sum()} / {len(iou)} = {100 * (iou >= 0.9).mean():.1f} %; "
          f"median IoU {np.median(iou):.3f}, min {iou.min():.3f}")


if __name__ == "__main__":
    main()
