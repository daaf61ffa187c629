"""The real snow scan (../shared/data/xrct/snow.tif, 100³ uint16): before/after counts and slices.

    PYTHONPATH=src python experiments/segment/snow_scan.py [--data ../shared/data] [--out experiments/segment]

"Before" is the previous pipeline (peak_local_max markers, no merge, pore filling or fragment
check) at two marker spacings, 4 voxels (tuned for this scan in tests/test_segment.py) and 12
voxels (main's conf default of 120 µm at the issue's 10 µm voxels); "after" is segment_volume's
defaults, which need no length. Writes snow_slices.png (the middle plane of each, labels in
random colours) and prints one JSON line per method.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mbgen.io.volumes import read_volume
from mbgen.segment import segment_volume

PREVIOUS = dict(markers="peak_local_max", merge=False, fill_pores=False, drop_fragments=False, border_ratio=1.0,
                split_level=0.0, join_pieces=False)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent))
    args = ap.parse_args()
    vol = read_volume(Path(args.data) / "xrct" / "snow.tif")
    runs = {"previous, spacing 4 voxels": dict(PREVIOUS, min_distance=4.0),
            "previous, spacing 12 voxels": dict(PREVIOUS, min_distance=12.0),
            "ours (defaults)": {}}
    out = {}
    for name, opts in runs.items():
        res = segment_volume(vol, voxel_size=1.0, denoise="gaussian", **opts)
        t = res.table
        fragments = segment_volume(vol, voxel_size=1.0, denoise="gaussian", **{**opts, "drop_fragments": False}).report["fragments"]
        row = {"method": name, **{k: round(float(v), 3) for k, v in res.report.items()},
               "fragments_before_dropping": int(fragments),
               "median_equivalent_diameter": round(float(t.equivalent_diameter.median()), 2) if len(t) else None,
               "median_porosity": round(float(t.porosity.median()), 4) if len(t) else None}
        print(json.dumps(row), flush=True)
        out[name] = res.labels
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(0)
    mid = vol.shape[0] // 2
    fig, axes = plt.subplots(1, 1 + len(out), figsize=(4 * (1 + len(out)), 4.2))
    axes[0].imshow(vol[mid], cmap="gray")
    axes[0].set_title(f"snow.tif, plane {mid}")
    for ax, (name, lab) in zip(axes[1:], out.items()):
        colours = rng.random((int(lab.max()) + 1, 3))
        colours[0] = 0
        ax.imshow(colours[lab[mid]])
        ax.set_title(f"{name}: {int(lab.max())} grains", fontsize=9)
    for ax in axes:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(Path(args.out) / "snow_slices.png", dpi=90)


if __name__ == "__main__":
    main()
