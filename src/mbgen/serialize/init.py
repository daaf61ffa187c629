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

__all__ = ["estimate_normals", "outward_normals", "interior_points", "interior_seed", "edge_scores", "edge_centres"]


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
    d, j = cKDTree(H).query(q, workers=-1)
    sd = np.sum((q - H[j]) * nrm[j], axis=1)
    keep = sd < 0
    if keep.sum() < 4:
        # normals disagree with the hull (e.g. inward-oriented): fall back to the convex hull interior
        keep = np.ones(len(q), dtype=bool)
    return q[keep], d[keep]


def edge_scores(points: np.ndarray, normals: np.ndarray, neighbours: int = 16):
    """How much the surface turns around each point: 1 − |mean of its neighbours' unit normals|
    (0 on a flat face, larger on edges and corners), and that mean normal, unit length; (m,), (m, 3)."""
    _, nb = cKDTree(points).query(points, k=min(neighbours, len(points)), workers=-1)
    mean = normals[nb].mean(axis=1)
    norm = np.linalg.norm(mean, axis=1)
    return 1.0 - norm, mean / np.maximum(norm, 1e-12)[:, None]


def edge_centres(hull: Hull, count: int, depth: float, *, neighbours: int = 16):
    """`count` control points just inside the grain's edges and corners: centres (count, 3), k (count,).

    Hull points are picked greedily by score × distance to those already picked (a farthest-point
    sampling weighted by `edge_scores`, so the picks spread over different edges), and each
    centre sits `depth` (fitting frame) inward along its neighbourhood's mean normal, with
    k = depth², a ball that just reaches the picked point. A centre outside the convex hull is
    pulled halfway back to the point until it is inside.
    """
    H = hull.points
    if count <= 0:
        return np.zeros((0, 3)), np.zeros(0)
    score, mean = edge_scores(H, outward_normals(hull), neighbours)
    score = np.maximum(score, 0.0) + 1e-6
    picked = [int(np.argmax(score))]
    dmin = np.linalg.norm(H - H[picked[0]], axis=1)
    for _ in range(1, min(count, len(H))):
        j = int(np.argmax(score * dmin))
        picked.append(j)
        dmin = np.minimum(dmin, np.linalg.norm(H - H[j], axis=1))
    p = H[picked]
    d = np.full(len(p), float(depth))
    c = p - d[:, None] * mean[picked]
    for _ in range(8):
        out = ~inside_halfspace(hull.equations, c, tol=-1e-9)
        if not out.any():
            break
        d[out] *= 0.5
        c[out] = p[out] - d[out, None] * mean[picked][out]
    return c, d**2


def interior_seed(hull: Hull, n: int, *, grid: int = 24, rng: np.random.Generator | int = 0,
                  edge_fraction: float = 0.0, edge_depth: float = 0.2):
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
    edge_fraction : float
        Share of the n control points seeded just inside edges and corners (`edge_centres`)
        instead of by k-means of the interior (0: k-means only).
    edge_depth : float
        How far inside those sit (fitting frame, unit RMS radius when normalised).
    """
    q, r = interior_points(hull, grid=grid)
    rng = np.random.default_rng(rng)
    ne = int(round(edge_fraction * n))
    nb = n - ne
    if len(q) >= nb:
        cent, _ = kmeans2(q, nb, minit="++", seed=rng, iter=20) if nb > 0 else (np.zeros((0, 3)), None)
    else:
        cent = q[rng.integers(len(q), size=nb)]
    tree = cKDTree(hull.points)
    d, _ = tree.query(cent)
    k = d**2
    if ne > 0:
        ce, ke = edge_centres(hull, ne, edge_depth)
        if len(ce) < ne:  # fewer hull points than asked: fill with interior draws
            extra = q[rng.integers(len(q), size=ne - len(ce))]
            ce = np.concatenate([ce, extra])
            ke = np.concatenate([ke, tree.query(extra)[0] ** 2])
        cent, k = np.concatenate([cent, ce]), np.concatenate([k, ke])
    from mbgen.serialize.kernel import field_at_jit

    f = np.asarray(field_at_jit(k.astype(np.float32), cent.astype(np.float32), hull.points.astype(np.float32)))
    k = k / max(float(np.median(f)), 1e-12)
    return k, cent
