"""How the scans' normals are signed, before and after `mbgen.serialize.hull.orient_normals`.

    python experiments/fit_angular/normals.py GRAINS.npz

GRAINS is a segment stage's grains.npz (`mbgen data=cobble_20 'stages=[segment]'`). For each grain's
hull (the serializer's defaults: outlier removal, 2,000 points), the share of normals that face the
centroid after the old global flip ("given") and after `orient_normals` ("oriented"), the share the
latter changed, and, where a true solid exists, the share of normals that agree in sign with the
true mesh's face normal at the nearest point (points within 1 % of the stone's length of the mesh).
A spanning-tree propagation (Hoppe et al. 1992) is shown beside it for comparison.
"""

import sys

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from mbgen.io.grains import GrainSet
from mbgen.serialize.fit import serializer_config
from mbgen.serialize.hull import orient_normals, prepare_hull
from mbgen.serialize.init import outward_normals


def spanning_tree(P, N, k=10):
    """Hoppe et al.'s orientation: signs propagated along the minimum spanning tree of 1 - |n_i . n_j|."""
    m = len(P)
    _, nb = cKDTree(P).query(P, k=k + 1)
    i, j = np.repeat(np.arange(m), k), nb[:, 1:].ravel()
    g = coo_matrix((1.0 - np.abs(np.sum(N[i] * N[j], 1)) + 1e-6, (i, j)), shape=(m, m)).tocsr()
    t = minimum_spanning_tree(g.maximum(g.T))
    t = t.maximum(t.T)
    _, lab = connected_components(t, directed=False)
    c = P.mean(0)
    align = np.abs(np.sum((P - c) * N, 1))
    s = np.zeros(m)
    for comp in np.unique(lab):
        idx = np.flatnonzero(lab == comp)
        r = idx[np.argmax(align[idx])]
        order, pred = breadth_first_order(t, r, directed=False)
        s[r] = 1.0 if N[r] @ (P[r] - c) > 0 else -1.0
        for v in order[1:]:
            s[v] = s[pred[v]] * (1.0 if N[pred[v]] @ N[v] >= 0 else -1.0)
    out = N * s[:, None]
    return out if np.mean(np.sum((P - c) * out, 1) > 0) >= 0.5 else -out


def main():
    cfg = serializer_config("default")
    print("| grain | facing in: given | spanning tree | oriented | changed | agree with mesh: given | spanning tree | oriented |")
    print("|---|---|---|---|---|---|---|---|")
    for g in GrainSet.load(sys.argv[1]).grains:
        h = prepare_hull(g.points, normals=g.normals, m=int(cfg.m), outlier_neighbours=int(cfg.outlier_neighbours),
                         outlier_std=float(cfg.outlier_std))
        P, given = h.points, outward_normals(h)
        oriented, _ = orient_normals(P, given, neighbours=int(cfg.orient_neighbours), agree=float(cfg.orient_agree),
                                     inward_max=float(cfg.orient_inward_max), name=g.name)
        tree = spanning_tree(P, given)
        c = P.mean(0)
        inward = [f"{100 * np.mean(np.sum((P - c) * v, 1) < 0):.1f} %" for v in (given, tree, oriented)]
        changed = f"{100 * np.mean(np.sum(given * oriented, 1) < 0):.1f} %"
        agree = ["–"] * 3
        if g.mesh is not None:
            _, d, tri = trimesh.proximity.closest_point(g.mesh, h.from_frame(P))
            near = d < 0.01 * g.mesh.extents.max()
            tn = g.mesh.face_normals[tri][near]
            agree = [f"{100 * np.mean(np.sum(tn * v[near], 1) > 0):.1f} %" for v in (given, tree, oriented)]
        print(f"| {g.name} | " + " | ".join(inward + [changed] + agree) + " |", flush=True)


if __name__ == "__main__":
    main()
