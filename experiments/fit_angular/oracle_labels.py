"""How wrong are the stage's own occupancy labels (from the scan's normals) against the true solid?

    python experiments/fit_angular/oracle_labels.py GRAINS.npz [--seed 0] [--points 2000]

For each grain with a true solid: the stage's labelled pool (`mbgen.serialize.occupancy.occupancy_labels`
with conf/serializer/default.yaml's occupancy block and the stage's random stream), and for `points`
of its points drawn at random the exact label, the parity of the true solid's crossings below the
point (`mbgen.serialize.metrics.mesh_occupancy` on a one-node grid at the point). Prints the share
of wrong labels, all and by distance to the true surface (fitting frame, unit RMS radius).
"""

import argparse

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from mbgen.io.grains import GrainSet
from mbgen.serialize.fit import grain_id, hull_from_config, serializer_config
from mbgen.serialize.metrics import mesh_occupancy
from mbgen.serialize.occupancy import occupancy_labels


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("grains")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--points", type=int, default=2000)
    a = ap.parse_args()
    cfg = serializer_config("default")
    o = cfg.occupancy
    print("| stone | wrong labels | inside labelled outside | outside labelled inside | wrong within 0.03 | wrong 0.03–0.15 | wrong beyond 0.15 |")
    print("|---|---|---|---|---|---|---|")
    tot = []
    for g in [g for g in GrainSet.load(a.grains).grains if g.mesh is not None]:
        h = hull_from_config(g.points, cfg, normals=g.normals, seed=a.seed, name=g.name)
        q, y = occupancy_labels(h, samples=int(o.samples), band=float(o.band), far_fraction=float(o.far_fraction),
                                neighbours=int(o.neighbours), rng=np.random.default_rng([a.seed, grain_id(g.name), 1]))
        mf = trimesh.Trimesh(h.to_frame(g.mesh.vertices), g.mesh.faces, process=False)
        pick = np.random.default_rng([a.seed, 7]).choice(len(q), a.points, replace=False)
        qq, yy = q[pick].astype(np.float64), y[pick]
        true = np.array([mesh_occupancy(mf, p, 1.0, (1, 1, 1))[0, 0, 0] for p in qq])
        d, _ = cKDTree(trimesh.sample.sample_surface(mf, 200000, seed=0)[0]).query(qq)
        wrong = (yy > 0) != true
        cells = [np.mean(wrong), np.mean(wrong & true), np.mean(wrong & ~true)]
        cells += [np.mean(wrong[m]) if m.any() else np.nan for m in (d < 0.03, (d >= 0.03) & (d < 0.15), d >= 0.15)]
        tot.append(cells)
        print(f"| {g.name} | " + " | ".join(f"{100 * c:.1f} %" for c in cells) + " |", flush=True)
    print("| median | " + " | ".join(f"{100 * c:.1f} %" for c in np.nanmedian(np.array(tot), axis=0)) + " |")


if __name__ == "__main__":
    main()
