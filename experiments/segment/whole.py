"""Whole-grain recovery on synthetic packings of each population: ours (the default) vs the previous pipeline.

    PYTHONPATH=src python experiments/segment/whole.py --kinds ottawa,rod,plate,shell --seeds 0,1,2

Each volume is made by mbgen.synth.volume.make_volume with its population's `volume` knobs (rod,
plate, shell: 160³ at 10 µm; Ottawa: the README's 128³ at 19 µm with 160 grains offered) and
cached under --cache. Scores (mbgen.segment.segmentation_scores) compare the kept grains with the
true grains filled: each true grain's own voxels plus the void it alone encloses (a closed shell's
cavity), which is what segmentation hands on (pore filling); a perforated or open shell's cavity
reaches the outside, so neither side fills it. Prints one JSON line per (kind, seed, method):
score_* are the scores, the rest the report.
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
                drop_fragments=False, border_ratio=1.0, split_level=0.0, join_pieces=False)
OTTAWA = dict(count=160, shape=[128, 128, 128], voxel_size=19.0)


def volume(kind, seed, count, cache: Path):
    # "surface": grains stop where their surfaces touch (mbgen.synth.volume since 2026-12-17);
    # volumes cached by the earlier voxel-contact packing have no suffix
    path = cache / f"{kind}_{seed}_surface.npz"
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


def filled(truth):
    """Each true grain with the voids it alone encloses (binary_fill_holes per grain, in its box)."""
    out = np.zeros_like(truth)
    for lab, sl in enumerate(ndimage.find_objects(truth), start=1):
        if sl is not None:
            out[sl][ndimage.binary_fill_holes(truth[sl] == lab) & (truth[sl] == 0) | (truth[sl] == lab)] = lab
    return out


def summary(path: Path) -> str:
    """Markdown table, per kind and method, of each score's mean ± sd over the seeds in `path`."""
    import pandas as pd

    rows = pd.read_json(path, lines=True)
    cols = [("score_true", "true grains", "{:.1f}"), ("score_kept", "kept", "{:.1f}"),
            ("score_recovered", "recovered at IoU ≥ 0.9 (%)", "{:.1f}"), ("score_fragments", "kept that are fragments (%)", "{:.1f}"),
            ("score_over", "over-split", "{:.1f}"), ("score_under", "under-split", "{:.1f}"),
            ("score_median_iou", "median IoU", "{:.3f}"), ("segment_s", "seconds", "{:.0f}")]
    pct = {"score_recovered", "score_fragments"}
    lines = ["| kind | method | seeds | " + " | ".join(c[1] for c in cols) + " |", "|" + "---|" * (3 + len(cols))]
    for (kind, method), g in rows.groupby(["kind", "method"], sort=False):
        cells = []
        for key, _, fmt in cols:
            v = g[key] * (100 if key in pct else 1)
            cells.append(fmt.format(v.mean()) + (" ± " + fmt.format(v.std(ddof=1)) if len(v) > 1 else ""))
        lines.append(f"| {kind} | {method} | {','.join(map(str, g.seed))} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kinds", default="ottawa,rod,plate,shell")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--count", type=int, default=40, help="grains offered to the packing (rod, plate, shell)")
    ap.add_argument("--cache", default="/tmp/mbgen_segment_volumes")
    ap.add_argument("--variant", action="append", default=[], metavar="KEY=VALUE",
                    help="also run the defaults with these segment_volume options changed, KEY=VALUE[,KEY=VALUE] (numbers, or none; repeatable: one method each)")
    ap.add_argument("--no-previous", action="store_true", help="skip the previous pipeline")
    ap.add_argument("--summarise", metavar="JSONL", help="print the mean ± sd table of these lines and stop")
    args = ap.parse_args()
    if args.summarise:
        print(summary(Path(args.summarise)))
        return
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    for kind in args.kinds.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            t = time.time()
            vol, truth, h = volume(kind, seed, args.count, cache)
            truth = filled(truth)
            t_synth = time.time() - t
            methods = [("ours", {})] + ([] if args.no_previous else [("previous", PREVIOUS)])
            for v in args.variant:
                opts = dict(kv.split("=", 1) for kv in v.split(","))
                methods.append((f"ours, {v}", {k: None if x.lower() == "none" else float(x) for k, x in opts.items()}))
            for method, opts in methods:
                t = time.time()
                res = segment_volume(vol, voxel_size=h, denoise="gaussian", **opts)
                sec = time.time() - t
                scores = segmentation_scores(truth, res.labels)
                print(json.dumps({"kind": kind, "seed": seed, "method": method, "shape": list(vol.shape),
                                  "voxel_size": h, "synth_s": round(t_synth, 1), "segment_s": round(sec, 1),
                                  **{f"score_{k}": round(v, 4) for k, v in scores.items()},
                                  **{k: round(float(v), 3) for k, v in res.report.items()}}), flush=True)


if __name__ == "__main__":
    main()
