"""Why the stones lose IoU: what the 8 truth meshes and their clouds hold, independent of any fit.

    MBGEN_DATA=/work/shared/data python diagnose.py

Per meshed stone: the mesh's closed components (an outer shell plus, for some, inner shells:
cavities no surface scan can show), the IoU cap those cavities put on any solid without them,
the cloud points more than 0.03 D_eq off the outer shell (and how many lie inside it), and what
the statistical outlier removal of the default config drops: points off the surface or points
on it (sparse regions); how closely the other cloud points lie on the mesh (signed distance of
1,500 of them, + inside) and how much of the mesh no cloud point comes near.
"""

import os
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from mbgen.io.grains import load_grains
from mbgen.serialize.fit import serializer_config
from mbgen.serialize.hull import remove_outliers

data = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
folder = data / "stones-eesd20"
cfg = serializer_config("default")
print("| stone | components | cavity cm³ / outer cm³ | IoU cap | cloud pts > 0.03 D off (inside) | SOR drops: off / on surface "
      "| signed dist of cloud to mesh / D: median, std | mesh area > 0.04 D from the cloud |")
print("|---|---|---|---|---|---|---|---|")
rng = np.random.default_rng(0)
for g in load_grains(folder, truth_meshes=folder / "meshes"):
    if g.mesh is None:
        continue
    parts = sorted(g.mesh.split(only_watertight=False), key=lambda p: -abs(p.volume))
    outer = parts[0].copy()
    if outer.volume < 0:
        outer.invert()
    cav = sum(abs(p.volume) for p in parts[1:])
    D = (6 * outer.volume / np.pi) ** (1 / 3)
    d, _ = cKDTree(trimesh.sample.sample_surface_even(outer, 60000, seed=0)[0]).query(g.points)
    off = d > 0.03 * D
    inside = int(outer.contains(g.points[off]).sum()) if off.any() else 0
    near = g.points[~off][rng.choice(int((~off).sum()), 1500, replace=False)]
    sd = trimesh.proximity.signed_distance(outer, near) / D  # + inside
    dm, _ = cKDTree(g.points).query(trimesh.sample.sample_surface_even(outer, 30000, seed=0)[0])
    keep = remove_outliers(g.points, neighbours=int(cfg.outlier_neighbours), std=float(cfg.outlier_std))
    print(f"| {g.name} | {len(parts)} | {cav * 1e6:.1f} / {outer.volume * 1e6:.1f} | {1 - cav / outer.volume:.3f} | "
          f"{int(off.sum())} of {len(g.points)} ({inside}) | {int(np.sum(~keep & off))} / {int(np.sum(~keep & (d < 0.01 * D)))} | "
          f"{np.median(sd):+.4f}, {sd.std():.4f} | {np.mean(dm > 0.04 * D):.3f} |")
