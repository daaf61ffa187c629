"""Interior initialisation: control points seeded in the grain's interior, k from the inscribed radius.

Beyond the paper (whose GA starts from random points inside the convex hull). A point cloud has
no interior, so one is derived from outward normals: a candidate q (a grid over the hull box,
inside the convex hull) is inside the grain when (q − p)·n_p < 0 for its nearest surface point p
with normal n_p (the sign of the distance to the tangent plane; this is exact near a smooth
surface and the usual way an oriented cloud defines inside/outside, as in Hoppe et al. 1992).
Clouds without normals get PCA normals of their 12 nearest neighbours, oriented away from the
centroid (fine for star-shaped grains, approximate for deep concavities).

The interior points are grouped by k-means (scipy) into n clusters; each cluster centre becomes a
control point with k = r², r its distance to the surface (the local inscribed radius). The field
of n overlapping spheres overshoots, so all k are then scaled by one factor that puts the median
of f over H at 1 (f is linear in k, so this is closed form).
"""

from __future__ import annotations

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.spatial import cKDTree

from mbgen.serialize.hull import Hull, inside_halfspace

__all__ = ["estimate_normals", "outward_normals", "interior_points", "interior_seed"]


def estimate_normals(points: np.ndarray, neighbours: int = 12) -> np.ndarray:
    """PCA normals of each point's neighbourhood, oriented away from the centroid; shape (m, 3)."""
    tree = cKDTree(points)
    _, nb = tree.query(points, k=min(neighbours, len(points)))
    q = points[nb] - points[nb].mean(axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    nrm = vt[:, -1, :]
    flip = np.sum(nrm * (points - points.mean(axis=0)), axis=1) < 0
    nrm[flip] *= -1
    return nrm


def outward_normals(hull: Hull) -> np.ndarray:
    """The hull's normals (or PCA estimates), flipped so that most point away from the centroid; (m, 3)."""
    H = hull.points
    nrm = hull.normals if hull.normals is not None else estimate_normals(H)
    # scanners export normals with either orientation (the eesd stones' point inwards): make the
    # majority point away from the centroid, the orientation of a closed outward surface
    if np.mean(np.sum(H * nrm, axis=1) > 0) < 0.5:
        nrm = -nrm
    return nrm


def interior_points(hull: Hull, *, grid: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Grid points inside the grain and their distance to the surface (fitting frame).

    Returns
    -------
    q : ndarray of shape (Q, 3)
    r : ndarray of shape (Q,)
        Distance to the nearest hull point (local inscribed radius).
    """
    H = hull.points
    nrm = outward_normals(hull)
    axes = [np.linspace(hull.lo[i], hull.hi[i], grid) for i in range(3)]
    q = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    q = q[inside_halfspace(hull.equations, q, tol=-1e-9)]
    d, j = cKDTree(H).query(q)
    sd = np.sum((q - H[j]) * nrm[j], axis=1)
    keep = sd < 0
    if keep.sum() < 4:
        # normals disagree with the hull (e.g. inward-oriented): fall back to the convex hull interior
        keep = np.ones(len(q), dtype=bool)
    return q[keep], d[keep]


def interior_seed(hull: Hull, n: int, *, grid: int = 24, rng: np.random.Generator | int = 0):
    """One individual (k (n,), centers (n, 3)) seeded in the interior, fitting frame.

    Parameters
    ----------
    hull : Hull
    n : int
        Control points.
    grid : int
        Candidate grid points per axis of the hull box.
    rng : numpy Generator or int
        Seeds k-means.
    """
    q, r = interior_points(hull, grid=grid)
    rng = np.random.default_rng(rng)
    if len(q) >= n:
        cent, _ = kmeans2(q, n, minit="++", seed=rng, iter=20)
    else:
        cent = q[rng.integers(len(q), size=n)]
    d, _ = cKDTree(hull.points).query(cent)
    k = d**2
    from mbgen.serialize.kernel import field_at_jit

    f = np.asarray(field_at_jit(k.astype(np.float32), cent.astype(np.float32), hull.points.astype(np.float32)))
    k = k / max(float(np.median(f)), 1e-12)
    return k, cent
