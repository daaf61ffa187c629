"""Why shells fail: planes of a synthetic shell packing, its filled true grains and what the defaults keep.

    PYTHONPATH=src python experiments/segment/shell_slices.py [--seed 0] [--out experiments/segment]

Uses whole.py's cached volume (made if missing). Writes shell_slices.png (three planes: the
greyscale, the filled true grains, the grains the defaults keep, and the regions they flag as
fragments, each label in a random colour) and prints, per true grain, whether its voxel truth
encloses a cavity (closed shell) or not (perforated or open), its best IoU and the kept or
flagged pieces that hold ≥ 10 % of it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mbgen.segment import segment_volume
from mbgen.segment.score import overlaps
from whole import filled, volume


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default="/tmp/mbgen_segment_volumes")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent))
    args = ap.parse_args()
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    vol, truth, h = volume("shell", args.seed, 40, cache)
    full = filled(truth)
    # every region after merging and the border rule, fragments kept so that they can be shown
    res = segment_volume(vol, voxel_size=h, denoise="gaussian", drop_fragments=False)
    flagged = np.r_[False, res.table.fragment.to_numpy()]
    kept = np.where(flagged[res.labels], 0, res.labels)
    pieces = np.where(flagged[res.labels], res.labels, 0)

    m = overlaps(full, res.labels)
    size_t, size_p = m.sum(axis=1), m.sum(axis=0)
    for t in range(1, m.shape[0]):
        iou = m[t, 1:] / (size_t[t] + size_p[1:] - m[t, 1:])
        cavity = size_t[t] - int((truth == t).sum())
        held = [f"{p}{'F' if flagged[p] else ''}:{m[t, p] / size_t[t]:.2f}" for p in np.flatnonzero(m[t, 1:] >= 0.1 * size_t[t]) + 1]
        print(f"true {t:2d} {'closed' if cavity else 'open/perforated':15s} best IoU {iou.max():.2f}  pieces (F = flagged fragment: share of the grain) {' '.join(held)}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(0)
    colours = rng.random((max(int(full.max()), int(res.labels.max())) + 1, 3))
    colours[0] = 0
    planes = np.linspace(0.35, 0.65, 3) * vol.shape[0]
    fig, axes = plt.subplots(3, 4, figsize=(14, 10.5))
    for row, z in zip(axes, planes.astype(int)):
        for ax, (title, image) in zip(row, [(f"plane {z}", None), ("true grains (filled)", full), ("kept", kept),
                                            ("flagged fragments (dropped)", pieces)]):
            ax.imshow(vol[z], cmap="gray") if image is None else ax.imshow(colours[image[z]])
            ax.set_title(title, fontsize=9)
            ax.axis("off")
    fig.suptitle(f"shell seed {args.seed}: {int(full.max())} true grains, {len(np.unique(kept[kept > 0]))} kept, "
                 f"{int(flagged.sum())} flagged as fragments", fontsize=10)
    fig.tight_layout()
    fig.savefig(Path(args.out) / "shell_slices.png", dpi=70)


if __name__ == "__main__":
    main()
