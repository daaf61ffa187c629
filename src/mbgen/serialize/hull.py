"""Hull preparation for the Metaball-Imaging fit (paper Appendix A.1, SPEC §2).

The hull H is the grain's surface points, subsampled evenly to at most m, translated so the
centroid is the origin and (optionally) divided by a length scale so that the optimiser works on
O(1) numbers. Translation and scale are kept so the avatar can be put back in scan coordinates:
x_scan = x * scale + translation, k_scan = k * scale**2 (f is invariant under that map).

The inside-the-hull test of the paper is the LP feasibility problem Eq. 8-9 (`inside_lp`);
`inside_halfspace` (the convex hull's facet inequalities) and `inside_delaunay` are exact
equivalents for a point set in general position, checked against the LP in the tests.
"""

from __future__ import annotations

import dataclasses
import logging

import numba
import numpy as np
from scipy.optimize import linprog
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, Delaunay, QhullError, cKDTree

__all__ = ["Hull", "prepare_hull", "remove_outliers", "orient_normals", "remove_hidden", "visible_points", "farthest_point_subsample", "inside_lp", "inside_halfspace", "inside_delaunay"]

MIN_POINTS = 10

log = logging.getLogger(__name__)


@dataclasses.dataclass
class Hull:
    """A prepared point hull in the fitting frame.

    Attributes
    ----------
    points : ndarray of shape (m, 3)
        Hull points H, centred (and scaled): fitting-frame units.
    normals : ndarray of shape (m, 3) or None
        Outward unit normals at `points`, when known.
    translation : ndarray of shape (3,)
        Centroid of the input points, input units.
    scale : float
        Input length per fitting-frame length (> 0).
    equations : ndarray of shape (F, 4)
        Convex-hull facets [a, b] with a·x + b <= 0 inside (fitting frame).
    lo, hi : ndarray of shape (3,)
        Axis-aligned box of `points`.
    """

    points: np.ndarray
    normals: np.ndarray | None
    translation: np.ndarray
    scale: float
    equations: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def m(self) -> int:
        return len(self.points)

    def contains(self, x, tol: float = 1e-9) -> np.ndarray:
        """Exact inside-the-convex-hull test in the fitting frame, shape (...,)."""
        return inside_halfspace(self.equations, x, tol=tol)

    def to_frame(self, x) -> np.ndarray:
        """Input coordinates -> fitting frame."""
        return (np.asarray(x, dtype=np.float64) - self.translation) / self.scale

    def from_frame(self, x) -> np.ndarray:
        """Fitting frame -> input coordinates."""
        return np.asarray(x, dtype=np.float64) * self.scale + self.translation


def _check_points(points, name: str) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name}: points must have shape (m, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        bad = int(np.argwhere(~np.isfinite(pts).all(axis=1))[0, 0])
        raise ValueError(f"{name}: points contain NaN or infinite coordinates (first at row {bad})")
    uniq = np.unique(pts, axis=0)
    if len(uniq) < MIN_POINTS:
        raise ValueError(f"{name}: only {len(uniq)} distinct points; a hull needs at least {MIN_POINTS}")
    centred = uniq - uniq.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] == 0 or sv[-1] / sv[0] < 1e-9:
        raise ValueError(f"{name}: all points are coplanar (or collinear); a grain surface must enclose a volume")
    return pts


def farthest_point_subsample(points: np.ndarray, m: int, rng: np.random.Generator | int = 0) -> np.ndarray:
    """Indices of m points spread evenly over the set, by greedy farthest-point sampling.

    Hand-written because neither SciPy nor trimesh offers farthest-point sampling of a bare point
    cloud (trimesh's even sampling needs a mesh). O(m · len(points)) NumPy work.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    m : int
        Number to keep; all are kept when N <= m.
    rng : numpy Generator or int
        Picks the first point.

    Returns
    -------
    idx : ndarray of shape (min(m, N),) of int
    """
    rng = np.random.default_rng(rng)
    N = len(points)
    if N <= m:
        return np.arange(N)
    return _farthest_points(np.ascontiguousarray(points, dtype=np.float64), m, int(rng.integers(N)))


# Compiled loops (numba) rather than NumPy: the NumPy forms paid one pass over memory per step
# (m passes of N points for the subsample, a (points, facets) block for the inside test): the hull
# took 0.47 s of a grain fitted alone, 0.06 s with the loops (profile_grain.py,
# experiments/serialize_ga_vs_nlopt section 2); the loops give the same picks and the same test,
# with the same float64 arithmetic, in one pass each.
@numba.njit(cache=True, nogil=True)
def _farthest_points(p, m, first):
    N = p.shape[0]
    idx = np.empty(m, dtype=np.int64)
    idx[0] = first
    d2 = np.empty(N)
    for j in range(N):
        dx, dy, dz = p[j, 0] - p[first, 0], p[j, 1] - p[first, 1], p[j, 2] - p[first, 2]
        d2[j] = dx * dx + dy * dy + dz * dz
    for i in range(1, m):
        best = 0
        for j in range(1, N):
            if d2[j] > d2[best]:
                best = j
        idx[i] = best
        for j in range(N):
            dx, dy, dz = p[j, 0] - p[best, 0], p[j, 1] - p[best, 1], p[j, 2] - p[best, 2]
            e = dx * dx + dy * dy + dz * dz
            if e < d2[j]:
                d2[j] = e
    return idx


@numba.njit(cache=True, nogil=True)
def _inside_facets(x, eq, tol):
    out = np.empty(x.shape[0], dtype=np.bool_)
    for i in range(x.shape[0]):
        ok = True
        for f in range(eq.shape[0]):
            if x[i, 0] * eq[f, 0] + x[i, 1] * eq[f, 1] + x[i, 2] * eq[f, 2] + eq[f, 3] > tol:
                ok = False
                break
        out[i] = ok
    return out


def remove_outliers(points: np.ndarray, *, neighbours: int = 8, std: float = 2.0) -> np.ndarray:
    """Mask of points kept by statistical outlier removal (as in PCL / Open3D).

    A point is dropped when its mean distance to its `neighbours` nearest points exceeds the
    mean of that distance over the cloud by `std` standard deviations. Scans carry such strays
    (table points, spray at edges: 4 % of stone 2 of stones-eesd20 lies > 3 % of D off the mesh),
    and a fit that must pass through them bulges. `std` <= 0 keeps everything.
    """
    if std <= 0 or len(points) <= neighbours + 1:
        return np.ones(len(points), dtype=bool)
    d, _ = cKDTree(points).query(points, k=neighbours + 1, workers=-1)
    md = d[:, 1:].mean(axis=1)
    return md <= md.mean() + std * md.std()


def _sphere_directions(n: int) -> np.ndarray:
    """n near-uniform unit vectors (Fibonacci sphere); shape (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    t = np.pi * (1.0 + 5.0**0.5) * i
    return np.stack([r * np.cos(t), r * np.sin(t), z], axis=1)


def visible_points(points: np.ndarray, *, views: int = 40, gamma: float = 2.0, distance: float = 3.0) -> np.ndarray:
    """Points of a cloud seen from at least one of `views` viewpoints around it; bool (N,).

    Hidden point removal of Katz, Tal and Basri (2007, "Direct visibility of point sets"): seen
    from a viewpoint C, the points are flipped spherically about C (q -> q + 2 (R - |q|) q / |q|,
    R = 10^gamma max |q|) and a point is visible when it is a vertex of the convex hull of the
    flipped set and C. The viewpoints lie on a sphere of `distance` times the cloud's radius.
    Written here with SciPy's Qhull because Open3D (which has one view of it) is not a dependency.
    """
    P = np.asarray(points, dtype=np.float64)
    c = P.mean(axis=0)
    r0 = float(np.linalg.norm(P - c, axis=1).max())
    seen = np.zeros(len(P), bool)
    for d in _sphere_directions(int(views)):
        q = P - (c + d * distance * r0)
        nq = np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-300)
        flipped = q + 2.0 * (nq.max() * 10.0**gamma - nq) * q / nq
        v = ConvexHull(np.vstack([flipped, np.zeros(3)])).vertices
        seen[v[v < len(P)]] = True
    return seen


def remove_hidden(points: np.ndarray, *, views: int = 40, gamma: float = 2.0, gap: float = 0.01,
                  sample: int = 4000) -> np.ndarray:
    """Keep-mask (N,) that drops the points of a cloud lying inside the grain, not on its skin.

    Visibility is judged on a farthest-point sample of `sample` points (cost): a sample point is
    hidden when `visible_points` does not see it from outside and it lies farther than `gap` times
    the cloud's longest extent from every seen one; every point takes its nearest sample point's verdict.
    """
    P = np.asarray(points, dtype=np.float64)
    if views <= 0 or len(P) < MIN_POINTS:
        return np.ones(len(P), bool)
    sub = P[farthest_point_subsample(P, min(int(sample), len(P)), 0)]
    seen = visible_points(sub, views=views, gamma=gamma)
    d, _ = cKDTree(sub[seen]).query(sub, workers=-1)
    keep_sub = d <= gap * float(np.ptp(P, axis=0).max())
    _, j = cKDTree(sub).query(P, workers=-1)
    return keep_sub[j]


def orient_normals(points: np.ndarray, normals: np.ndarray, *, neighbours: int = 10, agree: float = 0.5,
                   inward_max: float = 0.1, name: str = "points") -> tuple[np.ndarray, str]:
    """A scan's normals with one orientation, outward; returns (normals (N, 3), note).

    Scanners export normals whose sign is set per patch or towards a camera, not by the solid, and
    the shared stones show both: stone 3 has 6.7 % of its points' normals pointing into the stone
    (against its true mesh), in patches; stone 1, a flat stone, has the whole underside's normals
    turned in (35 % of its points). The fit's occupancy labels and edge seeds read these signs.

    1. Patches: points joined to a neighbour (of `neighbours` nearest) whose normal agrees to
       n_i · n_j > `agree` belong to one patch; a patch takes the sign for which its normals
       point away from the centroid, summed over its points (a concave dent inside a patch keeps
       its inward-looking normals; a flipped patch is turned as a whole).
    2. Points that disagree with most of their neighbours are turned (ten sweeps).
    3. When more than `inward_max` of the normals still point towards the centroid, the field is
       not one consistent orientation (the signs wrap through a smooth edge, as a camera-facing
       orientation does): each normal is turned away from the centroid, the right choice for a
       star-shaped grain, and the note says so.

    Local propagation alone (Hoppe et al. 1992's spanning tree) cannot mend case 3 and was
    measured worse than the centroid rule there (experiments/fit_angular, "Normals").
    """
    if int(neighbours) < 1 or not -1.0 < float(agree) < 1.0 or not 0.0 <= float(inward_max) <= 1.0:
        raise ValueError(f"{name}: orienting normals needs neighbours >= 1, -1 < agree < 1 and 0 <= inward_max <= 1, "
                         f"got {neighbours}, {agree}, {inward_max}")
    P = np.asarray(points, dtype=np.float64)
    N = np.asarray(normals, dtype=np.float64).copy()
    m = len(P)
    k = min(int(neighbours), m - 1)
    if k < 1:
        return N, ""
    _, nb = cKDTree(P).query(P, k=k + 1, workers=-1)
    nb = nb[:, 1:]
    out = P - P.mean(axis=0)  # from the centroid
    radial = np.sum(out * N, axis=1)
    rows = np.repeat(np.arange(m), k)
    cols = nb.ravel()
    tied = np.sum(N[rows] * N[cols], axis=1) > agree
    graph = coo_matrix((np.ones(int(tied.sum())), (rows[tied], cols[tied])), shape=(m, m))
    _, patch = connected_components(graph, directed=False)
    turn = np.bincount(patch, weights=radial) < 0
    N[turn[patch]] *= -1.0
    for _ in range(10):
        against = np.einsum("ij,ikj->i", N, N[nb]) < 0
        if not against.any():
            break
        N[against] *= -1.0
    facing_in = np.sum(out * N, axis=1) < 0
    inward = float(np.mean(facing_in))
    if inward > inward_max:
        N[facing_in] *= -1.0
        note = (f"{name}: {100 * inward:.0f} % of the scan's normals point into the grain after mending flipped "
                f"patches (more than {100 * inward_max:.0f} %): each normal was turned away from the centroid")
        log.warning(note)
        return N, note
    return N, ""


def prepare_hull(
    points,
    *,
    m: int = 2000,
    outlier_neighbours: int = 8,
    outlier_std: float = 0.0,
    hidden_views: int = 0,
    hidden_gamma: float = 2.0,
    hidden_gap: float = 0.01,
    normals=None,
    orient: bool = False,
    orient_neighbours: int = 10,
    orient_agree: float = 0.5,
    orient_inward_max: float = 0.1,
    normalise: bool = True,
    scale: float | None = None,
    rng: np.random.Generator | int = 0,
    name: str = "points",
) -> Hull:
    """Subsample, centre and scale a grain's surface points into a `Hull` (paper A.1 'SOIR + TOC').

    Parameters
    ----------
    points : array of shape (N, 3)
        Surface points, any units.
    m : int
        Most hull points to keep (farthest-point subsampling).
    normals : array of shape (N, 3) or None
        Outward normals at `points`.
    orient, orient_neighbours, orient_agree, orient_inward_max : bool, int, float, float
        Give the hull's normals one outward orientation (`orient_normals`).
    outlier_neighbours, outlier_std : int, float
        Statistical outlier removal before subsampling (`remove_outliers`); std <= 0 disables.
    normalise : bool
        Divide by the RMS distance to the centroid (unless `scale` is given).
    scale : float or None
        Explicit length scale (> 0); overrides `normalise`.
    rng : numpy Generator or int
    name : str
        Used in error messages.

    Returns
    -------
    Hull
    """
    pts = _check_points(points, name)
    if m < MIN_POINTS:
        raise ValueError(f"{name}: m={m} hull points is too few (need >= {MIN_POINTS})")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != pts.shape:
            raise ValueError(f"{name}: normals shape {normals.shape} != points shape {pts.shape}")
        if not np.all(np.isfinite(normals)):
            raise ValueError(f"{name}: normals contain NaN or infinite values")
    keep = remove_outliers(pts, neighbours=outlier_neighbours, std=outlier_std)
    if keep.sum() < MIN_POINTS:
        raise ValueError(f"{name}: outlier removal left {int(keep.sum())} points (need >= {MIN_POINTS})")
    if hidden_views > 0:
        keep[keep] = remove_hidden(pts[keep], views=hidden_views, gamma=hidden_gamma, gap=hidden_gap)
    pts = pts[keep]
    if normals is not None:
        normals = normals[keep]
    idx = farthest_point_subsample(pts, m, rng)
    sub = pts[idx]
    # centroid of the full cloud: the subsample is even over the surface, the cloud may not be
    translation = pts.mean(axis=0)
    if scale is not None:
        if not np.isfinite(scale) or scale <= 0:
            raise ValueError(f"{name}: scale must be a positive finite number, got {scale}")
        s = float(scale)
    elif normalise:
        s = float(np.sqrt(np.mean(np.sum((sub - translation) ** 2, axis=1))))
    else:
        s = 1.0
    H = (sub - translation) / s
    try:
        hull = ConvexHull(H)
    except QhullError as exc:
        raise ValueError(f"{name}: convex hull failed ({str(exc).splitlines()[0]})") from exc
    nrm = None
    if normals is not None:
        nrm = normals[idx]
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        if orient:
            nrm, _ = orient_normals(H, nrm, neighbours=orient_neighbours, agree=orient_agree,
                                    inward_max=orient_inward_max, name=name)
    return Hull(points=H, normals=nrm, translation=translation, scale=s, equations=hull.equations,
                lo=H.min(axis=0), hi=H.max(axis=0))


def inside_lp(H, x) -> np.ndarray:
    """The paper's inside test: is there a ≥ 0 with Σa = 1 and Hᵀa = P? (Eq. 8-9, one LP per point).

    Parameters
    ----------
    H : ndarray of shape (m, 3)
    x : ndarray of shape (q, 3)

    Returns
    -------
    ndarray of shape (q,) of bool
    """
    H = np.asarray(H, dtype=np.float64)
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    A_eq = np.vstack([H.T, np.ones(len(H))])
    out = np.empty(len(x), dtype=bool)
    for i, p in enumerate(x):
        res = linprog(np.ones(len(H)), A_eq=A_eq, b_eq=np.append(p, 1.0), bounds=(0, None), method="highs")
        out[i] = res.status == 0
    return out


def inside_halfspace(equations, x, tol: float = 1e-9) -> np.ndarray:
    """Exact inside test from convex-hull facets a·x + b <= tol; x of shape (..., 3).

    Float64, a compiled loop over points and facets that stops at the first facet a point is
    outside of (`_inside_facets`).
    """
    x = np.asarray(x, dtype=np.float64)
    flat = np.ascontiguousarray(x.reshape(-1, 3))
    out = _inside_facets(flat, np.ascontiguousarray(equations, dtype=np.float64), float(tol))
    return out.reshape(x.shape[:-1])


def inside_delaunay(H, x) -> np.ndarray:
    """Exact inside test by locating x in a Delaunay tetrahedralisation of H; x of shape (..., 3)."""
    tri = Delaunay(np.asarray(H, dtype=np.float64))
    x = np.asarray(x, dtype=np.float64)
    return tri.find_simplex(x.reshape(-1, 3)).reshape(x.shape[:-1]) >= 0
