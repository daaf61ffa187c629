"""The seven shape features of a grain (SPEC §5, paper §3.2 Eqs. 3-6), for any closed triangle mesh.

For a closed, outward-oriented triangle mesh (or a metaball avatar, meshed first):

========  =========================================================  ==========
key       definition                                                 units
========  =========================================================  ==========
``A``     surface area                                               length²
``V``     volume (divergence theorem)                                length³
``CSF``   Corey shape factor L_s / sqrt(L_i L_l) (Eq. 3)             1
``Dn``    nominal diameter (6 V / π)^(1/3)                           length
``Ds``    projected-area diameter sqrt(4 A_p / π) (Eq. 4)            length
``Dns``   D_n / D_s                                                  1
``phi``   sphericity π^(1/3) (6 V)^(2/3) / A (Eq. 5)                 1
``C``     circularity π D_s / P_p (Eq. 6)                            1
========  =========================================================  ==========

L_s ≤ L_i ≤ L_l are the extents of the mesh along its principal axes of inertia. A_p is the
largest area of the particle's shadow (orthographic projection) over all viewing directions and
P_p the perimeter of that shadow's outline.

How the shadow is measured
--------------------------
Along a direction u, the faces whose outward normals point towards +u ("front faces") cover the
shadow; their union is the set of points with winding number w > 0 with respect to the
*contour edges* (edges between a front and a back face, oriented with the front face on the
left). So the shadow needs only the few hundred contour edges, not the thousands of faces:

* area: exact along each of `scanlines` rows (the rows' intervals with w > 0), midpoint rule
  across rows (relative error ~1e-4 at 512 rows for a circle);
* perimeter: each contour edge is split where other contour edges cross it (w is constant
  between crossings) and the pieces whose outer side has w = 0 (the outline) are summed, so the
  hidden parts of folded contours of non-convex grains are left out exactly.

The perimeter is exact for the mesh's polygonal shadow and the area is exact up to the rows;
no raster image, no staircase perimeter. (No polygon-union library such as shapely is
installed; rasterising every triangle finely enough for 1 % took ~3 s for one view of a
48k-face scanned stone in the tests, against ~0.4 s for all features here.)

How the direction of maximum projection is found
------------------------------------------------
Cauchy's formula, A(u) = ½ Σ_f |a_f n_f · u| over the faces, is the shadow area of a convex
body and an upper bound otherwise (overlapping layers count twice); it is one matrix product
for many directions. It ranks a Fibonacci lattice of `directions` viewing axes on the half
sphere (u and −u cast the same shadow); from the `candidates` best separate lattice directions,
Nelder–Mead in the tangent plane maximises the *true* shadow area (`refine_evals` evaluations
each). Near the maximum the area is flat, so a direction off by δ radians costs only ~δ².
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
from typing import Sequence

import numba
import numpy as np

__all__ = [
    "FEATURES",
    "PLOTTED",
    "REGISTRY",
    "Feature",
    "feature_key",
    "feature_label",
    "feature_unit",
    "mesh_measures",
    "projected_area",
    "projected_outline",
    "shape_features",
    "shape_features_many",
    "shape_features_alongside",
    "sphericities",
    "sphericity",
]


@dataclasses.dataclass(frozen=True)
class Feature:
    """One shape feature: its key (the column name everywhere), what it is, and how to show it."""

    key: str
    dimension: int  # power of the length unit (0: dimensionless)
    label: str  # axis label (matplotlib mathtext)
    aliases: tuple[str, ...] = ()  # other names a config may use for it
    panel: int | None = None  # position in the paper's figures and Appendix B; None: not shown there


# the one table of the features: every module that names, labels or plots a feature reads it
REGISTRY: tuple[Feature, ...] = (
    Feature("A", 2, r"surface area $A$", ("area",), panel=5),
    Feature("V", 3, r"volume $V$", ("volume",), panel=4),
    Feature("CSF", 0, r"Corey shape factor $CSF$", ("corey",), panel=3),
    Feature("Dn", 1, r"nominal diameter $D_n$"),
    Feature("Ds", 1, r"projected-area diameter $D_s$"),
    Feature("Dns", 0, r"$D_{ns} = D_n / D_s$", panel=2),
    Feature("phi", 0, r"sphericity $\phi$", ("sphericity",), panel=0),
    Feature("C", 0, r"circularity $C$", ("circularity",), panel=1),
)
FEATURES: tuple[str, ...] = tuple(f.key for f in REGISTRY)
# the features of the paper's figures and Appendix B, in their order (D_n and D_s enter through D_ns)
PLOTTED: tuple[str, ...] = tuple(f.key for f in sorted((f for f in REGISTRY if f.panel is not None), key=lambda f: f.panel))
_BY_NAME: dict[str, Feature] = {name: f for f in REGISTRY for name in (f.key, *f.aliases)}
_POWERS = {1: "", 2: "²", 3: "³"}


def feature_key(name: str, where: str = "feature") -> str:
    """The registry key of a feature given by its key or an alias (``"sphericity"`` → ``"phi"``).

    Raises ValueError naming `where` and listing the known names for anything else.
    """
    f = _BY_NAME.get(str(name))
    if f is None:
        known = ", ".join(f"{g.key}" + (f" ({', '.join(g.aliases)})" if g.aliases else "") for g in REGISTRY)
        raise ValueError(f"{where}: unknown feature '{name}'; known features (aliases): {known}")
    return f.key


def feature_unit(key: str, units: str) -> str:
    """The unit of a feature for a length unit `units` (``"A"``, ``"mm"`` → ``"mm²"``); "" when
    the feature is dimensionless, not in the registry, or `units` is empty."""
    f = _BY_NAME.get(key)
    return f"{units}{_POWERS[f.dimension]}" if f is not None and units and f.dimension else ""


def feature_label(key: str, units: str = "") -> str:
    """Axis label of a feature with its unit, e.g. ``volume $V$ (mm³)``; the key itself when unknown."""
    f = _BY_NAME.get(key)
    if f is None:
        return key
    unit = feature_unit(key, units)
    return f"{f.label} ({unit})" if unit else f.label


DETAILS: tuple[str, ...] = ("L_s", "L_i", "L_l", "A_p", "P_p", "u_x", "u_y", "u_z")


@dataclasses.dataclass(frozen=True)
class _Surface:
    """A validated closed mesh with the half-edge pairing the shadow needs."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int, outward oriented
    area_normals: np.ndarray  # (F, 3): unit normal times face area
    # (2, 3, E): the unit normals of each edge's two faces, laid out so that `dirs @ edge_normals[j]`
    # is one contiguous matrix product (a strided (E, 3) view made BLAS copy it on every call)
    edge_normals: np.ndarray
    edge_verts: np.ndarray  # (E, 2): the edge's vertices in the order of the first face's winding
    area: float
    volume: float
    axes: np.ndarray  # (3, 3) rows: the principal axes of inertia of the solid


def _closed_surface(vertices, faces, where: str) -> _Surface:
    """Validate a triangle mesh (closed, 2-manifold, consistently wound, not flat) and orient it outward."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise ValueError(f"{where}: vertices must have shape (V >= 4, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{where}: faces must be an integer array of shape (F >= 4, 3), got {f.shape} {f.dtype}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: vertices contain NaN or infinite values")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{where}: faces index vertices outside 0..{len(v) - 1}")
    # faces collapsed onto an edge (two equal indices, left by vertex merging) carry no area and
    # would pair their edge a third time; their neighbours meet directly across that edge
    f = _proper_faces(np.ascontiguousarray(f, dtype=np.int64))
    if len(f) < 4:
        raise ValueError(f"{where}: fewer than 4 non-degenerate faces")
    cross, area, volume, moments = _face_sums(v, f)
    scale = float(_extents(v, np.eye(3)).max())
    if scale <= 0:
        raise ValueError(f"{where}: all vertices coincide; the mesh is degenerate")
    a, b, skey, order = _half_edges(f, len(v))
    code, count, edge_normals, edge_verts = _edge_pairs(a, b, skey, order, cross)
    if code == 1:
        raise ValueError(f"{where}: mesh is not closed ({count} boundary edges); features need a watertight solid")
    if code == 2:
        raise ValueError(f"{where}: mesh is not 2-manifold ({count} edges shared by more than two faces)")
    if code == 3:
        raise ValueError(f"{where}: faces are not consistently wound (an edge is traversed twice in the same direction)")
    if abs(volume) <= 1e-9 * scale**3:
        raise ValueError(f"{where}: mesh encloses no volume ({volume:.3g}); it is flat or degenerate")
    if volume < 0:  # inward-wound: flip every face so normals point out
        f = f[:, ::-1].copy()
        return _closed_surface(v, f, where)
    return _Surface(
        vertices=v,
        faces=f,
        area_normals=0.5 * cross,
        edge_normals=edge_normals,
        edge_verts=edge_verts,
        area=area,
        volume=volume,
        axes=_principal_axes(moments),
    )


@numba.njit(cache=True, nogil=True)
def _face_sums(v, f):
    """One pass over the faces: their cross products (F, 3), the area, the volume, and the solid's
    moments about o, the vertices' mean (`_principal_axes`), packed as [V, ∫x (3), ∫x xᵀ (9)].

    Each face spans a signed tetrahedron with o (near the centroid, so the moments lose no
    digits, and exactly it for symmetric meshes); for the tetrahedron (o, a, b, c)
    ∫ x dV = V s / 4 and ∫ x xᵀ dV = V / 20 (a aᵀ + b bᵀ + c cᵀ + s sᵀ), s = a + b + c, x from o.
    Written out because trimesh's mass properties (the same integrals) cost ~20 ms on a 15k-face
    avatar mesh, and the NumPy version of this loop (cross products, einsums, matrix products
    over (F, 3, 3) temporaries) ~10 ms, more than the rest of the features.
    """
    n_faces = f.shape[0]
    o = np.zeros(3)
    for i in range(v.shape[0]):
        for c in range(3):
            o[c] += v[i, c]
    o /= v.shape[0]
    cross = np.empty((n_faces, 3))
    area2 = 0.0
    volume6 = 0.0
    moments = np.zeros(13)
    t = np.empty((3, 3))
    for q in range(n_faces):
        a, b, c = f[q, 0], f[q, 1], f[q, 2]
        ux, uy, uz = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        wx, wy, wz = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        cx = uy * wz - uz * wy
        cy = uz * wx - ux * wz
        cz = ux * wy - uy * wx
        cross[q, 0], cross[q, 1], cross[q, 2] = cx, cy, cz
        area2 += math.sqrt(cx * cx + cy * cy + cz * cz)
        volume6 += v[a, 0] * cx + v[a, 1] * cy + v[a, 2] * cz
        for r in range(3):
            t[0, r] = v[a, r] - o[r]
            t[1, r] = v[b, r] - o[r]
            t[2, r] = v[c, r] - o[r]
        vol = (
            t[0, 0] * (t[1, 1] * t[2, 2] - t[1, 2] * t[2, 1])
            + t[0, 1] * (t[1, 2] * t[2, 0] - t[1, 0] * t[2, 2])
            + t[0, 2] * (t[1, 0] * t[2, 1] - t[1, 1] * t[2, 0])
        ) / 6.0
        moments[0] += vol
        for r in range(3):
            sr = t[0, r] + t[1, r] + t[2, r]
            moments[1 + r] += vol * sr / 4.0
            for col in range(3):
                sc = t[0, col] + t[1, col] + t[2, col]
                moments[4 + 3 * r + col] += (
                    vol * (t[0, r] * t[0, col] + t[1, r] * t[1, col] + t[2, r] * t[2, col] + sr * sc) / 20.0
                )
    return cross, 0.5 * area2, volume6 / 6.0, moments


# Two small compiled loops: NumPy's column masks and its reductions along axis 0 of a (V, 3) array
# (strided, ~0.7 ms each on a 15k-face avatar mesh) cost more than the face sums.
@numba.njit(cache=True, nogil=True)
def _proper_faces(f):
    """The faces (F, 3) whose three vertices differ, in order."""
    keep = np.empty(f.shape[0], dtype=np.bool_)
    count = 0
    for q in range(f.shape[0]):
        keep[q] = f[q, 0] != f[q, 1] and f[q, 1] != f[q, 2] and f[q, 2] != f[q, 0]
        count += keep[q]
    out = np.empty((count, 3), dtype=np.int64)
    r = 0
    for q in range(f.shape[0]):
        if keep[q]:
            out[r, 0], out[r, 1], out[r, 2] = f[q, 0], f[q, 1], f[q, 2]
            r += 1
    return out


@numba.njit(cache=True, nogil=True)
def _extents(v, axes):
    """The vertices' extents (max - min) along each unit row of axes (3, 3), shape (3,)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(v.shape[0]):
        for r in range(3):
            x = v[i, 0] * axes[r, 0] + v[i, 1] * axes[r, 1] + v[i, 2] * axes[r, 2]
            lo[r] = min(lo[r], x)
            hi[r] = max(hi[r], x)
    return hi - lo


# A bucket sort by the lower vertex instead of NumPy's stable argsort of the keys (a radix sort,
# ~2 ms on a 15k-face avatar mesh, more than the rest of the surface check): a vertex starts only
# a handful of edges, so each bucket is put in order by the upper vertex with an insertion sort.
# Both sorts are stable, so `order` is the argsort's exactly and the edges come out in the same order.
@numba.njit(cache=True, nogil=True)
def _half_edges(f, n_vertices):
    """The half-edges a -> b of faces f (F, 3) (3 per face, face q's at 3q..3q+2), their undirected
    keys min(a, b) · V + max(a, b) in sorted order, and that stable sort order."""
    h = 3 * f.shape[0]
    a = np.empty(h, dtype=np.int64)
    b = np.empty(h, dtype=np.int64)
    key = np.empty(h, dtype=np.int64)
    start = np.zeros(n_vertices + 1, dtype=np.int64)
    for q in range(f.shape[0]):
        for s in range(3):
            i, j = f[q, s], f[q, (s + 1) % 3]
            a[3 * q + s], b[3 * q + s] = i, j
            lo, hi = min(i, j), max(i, j)
            key[3 * q + s] = lo * n_vertices + hi
            start[lo + 1] += 1
    for v in range(n_vertices):
        start[v + 1] += start[v]
    fill = start[:n_vertices].copy()
    order = np.empty(h, dtype=np.int64)
    skey = np.empty(h, dtype=np.int64)  # the keys in bucket (then sorted) order, beside `order`
    for e in range(h):
        lo = min(a[e], b[e])
        order[fill[lo]] = e
        skey[fill[lo]] = key[e]
        fill[lo] += 1
    for v in range(n_vertices):
        for q in range(start[v] + 1, start[v + 1]):
            e, ke = order[q], skey[q]
            r = q - 1
            while r >= start[v] and skey[r] > ke:
                order[r + 1], skey[r + 1] = order[r], skey[r]
                r -= 1
            order[r + 1], skey[r + 1] = e, ke
    return a, b, skey, order


@numba.njit(cache=True, nogil=True)
def _edge_pairs(a, b, skey, order, cross):
    """The edges of a closed, consistently wound 2-manifold from its half-edges a -> b (3 per
    face, face q's at 3q..3q+2), the keys' stable sort order and the keys in that order (`_half_edges`).

    A closed 2-manifold pairs every key exactly twice, once in each direction. Returns (code,
    count, edge_normals (2, 3, E), edge_verts (E, 2)): code 0 for a good mesh, 1 not closed
    (count: boundary edges), 2 not 2-manifold (count: edges of more than two faces), 3 not
    consistently wound. edge_normals are the unit normals of each edge's two faces; edge_verts
    follow the winding of the first. (A compiled loop: the NumPy version's strided compares and
    fancy indexing cost ~4 ms on a 15k-face avatar mesh.)
    """
    h = len(a)
    empty_n, empty_v = np.empty((2, 3, 0)), np.empty((0, 2), dtype=np.int64)
    # run lengths of equal keys: 1 is a boundary edge, > 2 a non-manifold one
    boundary, crowded, i = 0, 0, 0
    while i < h:
        j = i + 1
        while j < h and skey[j] == skey[i]:
            j += 1
        boundary += j - i == 1
        crowded += j - i > 2
        i = j
    if boundary:
        return 1, boundary, empty_n, empty_v
    if crowded:
        return 2, crowded, empty_n, empty_v
    n_edges = h // 2
    normals = np.empty((2, 3, n_edges))
    verts = np.empty((n_edges, 2), dtype=np.int64)
    tiny = np.finfo(np.float64).tiny
    unit = np.empty_like(cross)  # each face's unit normal, once (each face has three edges)
    for face in range(cross.shape[0]):
        norm = max(math.sqrt(cross[face, 0] ** 2 + cross[face, 1] ** 2 + cross[face, 2] ** 2), tiny)
        for c in range(3):
            unit[face, c] = cross[face, c] / norm
    for e in range(n_edges):
        h0, h1 = order[2 * e], order[2 * e + 1]
        if not (a[h0] == b[h1] and b[h0] == a[h1]):
            return 3, 0, empty_n, empty_v
        for side in range(2):
            face = (h0 if side == 0 else h1) // 3
            for c in range(3):
                normals[side, c, e] = unit[face, c]
        verts[e, 0], verts[e, 1] = a[h0], b[h0]
    return 0, 0, normals, verts


def _principal_axes(moments: np.ndarray) -> np.ndarray:
    """(3, 3) rows: eigenvectors of the solid's second moment about its centroid (those of its
    inertia tensor), from `_face_sums`' moments."""
    total, first, second = moments[0], moments[1:4], moments[4:].reshape(3, 3)
    centroid = first / total
    cov = second - total * np.outer(centroid, centroid)
    # a body with equal moments (a cube) has any axes; rounding noise would pick them, so entries
    # at the noise level are zero and such a body keeps the mesh's own axes
    cov[np.abs(cov) < 1e-12 * np.trace(cov)] = 0.0
    return np.linalg.eigh(cov)[1].T


def _basis(u: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal e1, e2 with e1 × e2 = u, so front faces (n · u > 0) project counter-clockwise."""
    return _bases(np.ascontiguousarray(u, dtype=np.float64).reshape(1, 3))[0]


@numba.njit(cache=True, nogil=True)
def _bases(dirs):
    """`_basis` of many unit directions (K, 3) at once, shape (K, 3, 2).

    e1 = u × (the axis least aligned with u, the first of equals), normalised; e2 = u × e1. A
    compiled loop: the shadow search calls this ~30 times per particle on a handful of
    directions, where NumPy's per-call overhead cost more than the arithmetic.
    """
    out = np.empty((dirs.shape[0], 3, 2))
    for q in range(dirs.shape[0]):
        x, y, z = dirs[q, 0], dirs[q, 1], dirs[q, 2]
        ax, ay, az = abs(x), abs(y), abs(z)
        if ax <= ay and ax <= az:  # u × x̂
            e = (0.0, z, -y)
        elif ay <= az:  # u × ŷ
            e = (-z, 0.0, x)
        else:  # u × ẑ
            e = (y, -x, 0.0)
        norm = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        e0, e1, e2 = e[0] / norm, e[1] / norm, e[2] / norm
        out[q, 0, 0], out[q, 1, 0], out[q, 2, 0] = e0, e1, e2
        out[q, 0, 1] = y * e2 - z * e1
        out[q, 1, 1] = z * e0 - x * e2
        out[q, 2, 1] = x * e1 - y * e0
    return out


def _contour(surface: _Surface, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projected contour edges along u, oriented with the front face on the left: (E, 2) start and end points."""
    u = np.ascontiguousarray(u, dtype=np.float64)
    buffers = [np.empty(len(surface.edge_verts)) for _ in range(4)]
    m = _contour_edges(surface.vertices, surface.edge_verts, surface.edge_normals, u, _basis(u), *buffers)
    x0, y0, x1, y1 = (b[:m] for b in buffers)
    return np.stack([x0, y0], axis=1), np.stack([x1, y1], axis=1)


@numba.njit(cache=True, nogil=True)
def _contour_edges(vertices, edge_verts, edge_normals, u, basis, x0, y0, x1, y1):
    """The contour edges along unit u: edges between a front face (n · u > 0) and a back face,
    oriented with the front face on the left (face 0's winding, or reversed), their ends projected
    on the basis (3, 2) into x0, y0 (start) and x1, y1 (end); returns how many. The one definition
    of a contour edge, for the shadow areas and the outline perimeter alike."""
    ux, uy, uz = u[0], u[1], u[2]
    ax, ay, az = basis[0, 0], basis[1, 0], basis[2, 0]
    bx, by, bz = basis[0, 1], basis[1, 1], basis[2, 1]
    m = 0
    for e in range(edge_verts.shape[0]):
        front0 = ux * edge_normals[0, 0, e] + uy * edge_normals[0, 1, e] + uz * edge_normals[0, 2, e] > 0
        front1 = ux * edge_normals[1, 0, e] + uy * edge_normals[1, 1, e] + uz * edge_normals[1, 2, e] > 0
        if front0 == front1:
            continue
        a, b = edge_verts[e, 0], edge_verts[e, 1]
        if not front0:
            a, b = b, a
        x0[m] = vertices[a, 0] * ax + vertices[a, 1] * ay + vertices[a, 2] * az
        y0[m] = vertices[a, 0] * bx + vertices[a, 1] * by + vertices[a, 2] * bz
        x1[m] = vertices[b, 0] * ax + vertices[b, 1] * ay + vertices[b, 2] * az
        y1[m] = vertices[b, 0] * bx + vertices[b, 1] * by + vertices[b, 2] * bz
        m += 1
    return m


def _shadow_areas(surface: _Surface, dirs: np.ndarray, rows: int) -> np.ndarray:
    """Shadow areas of the surface along unit directions (K, 3), shape (K,): the area of
    {w > 0} of the contour edges, exact along `rows` horizontal lines, midpoint rule across."""
    dirs = np.ascontiguousarray(dirs, dtype=np.float64)
    return _shadow_areas_kernel(
        surface.vertices, surface.edge_verts, surface.edge_normals, dirs, _bases(dirs), int(rows)
    )


# Written out as one compiled loop (numba, already installed with PoreSpy) because no library
# measures a polygon's shadow by scan lines, and the NumPy version it replaced (a nonzero over
# directions x edges, a repeat per crossing, a sort of all rows) cost ~4 ms per call in call
# overhead and temporaries, ~3x this loop; the shadow search makes ~20 calls per particle.
@numba.njit(cache=True, nogil=True)
def _shadow_areas_kernel(vertices, edge_verts, edge_normals, dirs, bases, rows):
    """`_shadow_areas`: for each direction, its contour edges (`_contour_edges`) projected on
    the direction's basis (e1, e2); then along each row
    y_j = ymin + (j + 1/2) dy the edges' crossings (half-open in y, so a vertex is crossed
    once), sorted by x, whose running sum of signs (a downward edge adds one) is the winding
    number between them."""
    count = dirs.shape[0]
    n_edges = edge_verts.shape[0]
    out = np.zeros(count)
    x0 = np.empty(n_edges)
    y0 = np.empty(n_edges)
    x1 = np.empty(n_edges)
    y1 = np.empty(n_edges)
    for k in range(count):
        m = _contour_edges(vertices, edge_verts, edge_normals, dirs[k], bases[k], x0, y0, x1, y1)
        ymin, ymax = np.inf, -np.inf
        for i in range(m):
            ymin = min(ymin, y0[i], y1[i])
            ymax = max(ymax, y0[i], y1[i])
        if m == 0 or not ymax > ymin:
            continue
        dy = (ymax - ymin) / rows
        # crossings per row: count, then fill (a counting sort by row)
        start = np.zeros(rows + 2, dtype=np.int64)
        j0s = np.empty(m, dtype=np.int64)
        j1s = np.empty(m, dtype=np.int64)
        for i in range(m):
            lo, hi = min(y0[i], y1[i]), max(y0[i], y1[i])
            j0 = int(np.ceil((lo - ymin) / dy - 0.5))
            j1 = int(np.ceil((hi - ymin) / dy - 0.5))
            j0s[i], j1s[i] = j0, j1
            for j in range(j0, j1):
                start[j + 1] += 1
        for j in range(rows + 1):
            start[j + 1] += start[j]
        total = start[rows + 1]
        xs = np.empty(total)
        signs = np.empty(total, dtype=np.int64)
        fill = start[: rows + 1].copy()
        for i in range(m):
            j0, j1 = j0s[i], j1s[i]
            if j1 <= j0:
                continue
            slope = (x1[i] - x0[i]) / (y1[i] - y0[i])
            sign = 1 if y1[i] < y0[i] else -1
            for j in range(j0, j1):
                y = ymin + (j + 0.5) * dy
                xs[fill[j]] = x0[i] + (y - y0[i]) * slope
                signs[fill[j]] = sign
                fill[j] += 1
        area = 0.0
        for j in range(rows + 1):
            s, t = start[j], start[j + 1]
            if t - s < 2:
                continue
            # insertion sort by x: a row holds a handful of crossings
            for q in range(s + 1, t):
                xq, sq = xs[q], signs[q]
                r = q - 1
                while r >= s and xs[r] > xq:
                    xs[r + 1], signs[r + 1] = xs[r], signs[r]
                    r -= 1
                xs[r + 1], signs[r + 1] = xq, sq
            w = 0
            for q in range(s, t - 1):
                w += signs[q]
                if w > 0:
                    area += xs[q + 1] - xs[q]
        out[k] = area * dy
    return out


def _outline_perimeter(p0: np.ndarray, p1: np.ndarray) -> float:
    """Length of the parts of the contour edges (start and end points (E, 2)) on the shadow's
    outline (outer side has w = 0)."""
    return float(_outline_kernel(np.ascontiguousarray(p0), np.ascontiguousarray(p1)))


# A compiled loop for the same reason as `_shadow_areas_kernel` (no polygon library; the NumPy
# version's (E, E) temporaries cost ~3 ms a particle).
@numba.njit(cache=True, nogil=True)
def _outline_kernel(p0, p1):
    """`_outline_perimeter`. Along an edge the winding number just outside it changes only where
    another contour edge crosses it, so each edge is split at those crossings and the winding
    number at one point per piece, just right of the edge, decides."""
    m0 = p0.shape[0]
    ax = np.empty(m0)
    ay = np.empty(m0)
    dx = np.empty(m0)
    dy = np.empty(m0)
    length = np.empty(m0)
    m = 0
    for i in range(m0):
        ex, ey = p1[i, 0] - p0[i, 0], p1[i, 1] - p0[i, 1]
        ln = math.hypot(ex, ey)
        if ln > 0:
            ax[m], ay[m], dx[m], dy[m], length[m] = p0[i, 0], p0[i, 1], ex, ey, ln
            m += 1
    if m == 0:
        return 0.0
    lo_x, hi_x, lo_y, hi_y = np.inf, -np.inf, np.inf, -np.inf
    for i in range(m):
        lo_x = min(lo_x, ax[i], ax[i] + dx[i])
        hi_x = max(hi_x, ax[i], ax[i] + dx[i])
        lo_y = min(lo_y, ay[i], ay[i] + dy[i])
        hi_y = max(hi_y, ay[i], ay[i] + dy[i])
    offset = 1e-9 * max(hi_x - lo_x, hi_y - lo_y)
    # horizontal bands, each listing the edges whose y range meets it: two edges can cross, and
    # an edge can count in a point's winding number, only within a band they share, which makes
    # both searches about linear in the edges instead of quadratic
    bands = max(1, m // 4)
    scale = bands / (hi_y - lo_y) if hi_y > lo_y else 0.0
    first = np.empty(m, dtype=np.int64)
    last = np.empty(m, dtype=np.int64)
    start = np.zeros(bands + 1, dtype=np.int64)
    for i in range(m):
        first[i] = min(bands - 1, int((min(ay[i], ay[i] + dy[i]) - lo_y) * scale))
        last[i] = min(bands - 1, int((max(ay[i], ay[i] + dy[i]) - lo_y) * scale))
        for b in range(first[i], last[i] + 1):
            start[b + 1] += 1
    for b in range(bands):
        start[b + 1] += start[b]
    members = np.empty(start[bands], dtype=np.int64)
    fill = start[:bands].copy()
    for i in range(m):
        for b in range(first[i], last[i] + 1):
            members[fill[b]] = i
            fill[b] += 1
    seen = np.full(m, -1, dtype=np.int64)
    cuts = np.empty(m + 2)
    total = 0.0
    for i in range(m):
        # where the other edges cross edge i, as fractions t of its length
        cuts[0], cuts[1] = 0.0, 1.0
        nc = 2
        for b in range(first[i], last[i] + 1):
            for q in range(start[b], start[b + 1]):
                j = members[q]
                if seen[j] == i:
                    continue
                seen[j] = i
                den = dx[i] * dy[j] - dy[i] * dx[j]
                if den == 0:
                    continue
                qx, qy = ax[j] - ax[i], ay[j] - ay[i]
                t = (qx * dy[j] - qy * dx[j]) / den
                r = (qx * dy[i] - qy * dx[i]) / den
                if 0 < t < 1 and 0 <= r <= 1:
                    cuts[nc] = t
                    nc += 1
        ts = np.sort(cuts[:nc])
        rx, ry = dy[i] / length[i], -dx[i] / length[i]
        for q in range(nc - 1):
            ta, tb = ts[q], ts[q + 1]
            if not tb > ta:
                continue
            mid = 0.5 * (ta + tb)
            px = ax[i] + mid * dx[i] + offset * rx
            py = ay[i] + mid * dy[i] + offset * ry
            # winding number of the probe: a downward edge left of it adds one, an upward one
            # subtracts one; half-open in y, so a ray through a vertex counts once
            w = 0
            b = min(bands - 1, max(0, int((py - lo_y) * scale)))
            for qq in range(start[b], start[b + 1]):
                e = members[qq]
                y0, y1 = ay[e], ay[e] + dy[e]
                if not (min(y0, y1) <= py < max(y0, y1)):
                    continue
                x = ax[e] + (py - y0) * (dx[e] / dy[e])
                if x < px:
                    w += 1 if y1 < y0 else -1
            if w == 0:
                total += length[i] * (tb - ta)
    return total


def projected_outline(mesh, direction, *, scanlines: int = 512):
    """Area and outline perimeter of a closed mesh's shadow along one or many viewing directions.

    Parameters
    ----------
    mesh : trimesh.Trimesh or tuple (vertices (V, 3), faces (F, 3))
        Closed, consistently wound triangle mesh (validated once for all directions).
    direction : array_like of shape (3,) or (m, 3)
        Viewing direction(s), any length; u and −u give the same shadow.
    scanlines : int
        Rows across the shadow for the area integral.

    Returns
    -------
    area : float or ndarray of shape (m,)
        Shadow area, length².
    perimeter : float or ndarray of shape (m,)
        Perimeter of the shadow's outline (outer boundary and the boundary of any holes), length.
    """
    surface = _as_surface(mesh, "mesh")
    dirs = np.asarray(direction, dtype=np.float64)
    one = dirs.ndim == 1
    units = np.array([_unit(u) for u in np.atleast_2d(dirs)])
    area = _shadow_areas(surface, units, scanlines)
    perimeter = np.array([_outline_perimeter(*_contour(surface, u)) for u in units])
    return (float(area[0]), float(perimeter[0])) if one else (area, perimeter)


def projected_area(mesh, directions, *, scanlines: int = 512) -> np.ndarray:
    """Shadow areas of a closed mesh along many viewing directions (m, 3); returns shape (m,), length².

    The area part of `projected_outline`, without the perimeter (which costs more on big meshes).
    """
    surface = _as_surface(mesh, "mesh")
    dirs = np.atleast_2d(np.asarray(directions, dtype=np.float64))
    return _shadow_areas(surface, np.array([_unit(u) for u in dirs]), scanlines)


def _unit(u) -> np.ndarray:
    u = np.asarray(u, dtype=np.float64).reshape(3)
    nrm = np.linalg.norm(u)
    if not np.isfinite(nrm) or nrm == 0:
        raise ValueError(f"viewing direction {u} has no length")
    return u / nrm


def _fibonacci_hemisphere(count: int) -> np.ndarray:
    """`count` nearly uniform unit vectors with z >= 0 (a Fibonacci lattice), shape (count, 3)."""
    i = np.arange(count) + 0.5
    z = 1.0 - i / count  # uniform in z on (0, 1]: equal-area bands of the half sphere
    r = np.sqrt(1.0 - z * z)
    theta = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=1)


@functools.cache
def _search_design() -> tuple[np.ndarray, np.ndarray]:
    """The search's ring of `_RING` unit tangent offsets (R, 2) and the pseudo-inverse (6, R + 1)
    that fits q(t) = c0 + g·t + ½ tᵀ H t to the centre and its ring: [1, x, y, x², xy, y²]."""
    angles = 2.0 * math.pi * np.arange(_RING) / _RING
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    pts = np.vstack([np.zeros(2), ring])
    design = np.column_stack([np.ones(len(pts)), pts, pts[:, 0] ** 2, pts[:, 0] * pts[:, 1], pts[:, 1] ** 2])
    return ring, np.linalg.pinv(design)


@functools.cache
def _lattice(count: int) -> np.ndarray:
    """`_fibonacci_hemisphere`, computed once per count (read-only)."""
    grid = _fibonacci_hemisphere(count)
    grid.flags.writeable = False
    return grid


def _maximise(surface: _Surface, cone: _Surface, cos_cone: float, u0: np.ndarray, value0: float, step: float,
              evals: int, fatol: float, rows: int) -> tuple[np.ndarray, float]:
    """Search on the half sphere from u0 for the largest shadow area; returns (u, area(u)).

    Each round evaluates, in one batched call, a ring of `_RING` directions at angle h around the
    centre (and the centre itself after a model step). The area is smooth near its maximum, so a
    quadratic in the two tangent coordinates is fitted to the centre and its ring (6 unknowns, 7
    values); where it is concave its peak, at most 2h away, becomes the next centre and h drops
    to a quarter (or to twice the step, if smaller). Where it is not (a ridge, a kink, noise), the
    round falls back to a compass move: the best ring direction if it gains more than `fatol`,
    else h halves. It stops when the next round would exceed `evals` evaluations or h is below
    the precision that matters (an error of δ rad costs ~δ² of the area). The fit's two or three
    rounds replace the six or more of halving alone; the best direction seen is returned, never
    worse than u0.

    `cone` holds the edges that can be contours within `cos_cone` of u0 (`_cone_edges`); a round
    whose directions all lie inside it measures on it, any other on the whole surface.
    """
    ring, solve = _search_design()
    u, value = _maximise_kernel(
        surface.vertices, surface.edge_verts, surface.edge_normals, cone.edge_verts, cone.edge_normals,
        float(cos_cone), np.ascontiguousarray(u0, dtype=np.float64), float(value0), float(step), int(evals),
        float(fatol), int(rows), ring, solve, _XATOL,
    )
    return u, float(value)


# The search as one compiled loop (2026-12-18, issue #17): the NumPy version spent ~5 ms a particle
# in per-round overhead (a pinv, eigvalsh and solve on 2x2 matrices, stacking and norms), more than
# its ~3 ms of shadow areas. The same rounds, in the same order, with closed forms for the 2x2
# algebra: every round's directions and decisions are those of the NumPy version to round-off.
# Each round also narrows the edges it scans to the cone around its centre that holds all its
# directions (`_cone_kernel`, the bound proved in `_cone_edges`; the kept edges keep their order,
# so the contours and areas are the same numbers): the rings shrink from step / 2 to ~1e-3 rad, so
# later rounds scan a few percent of the edges instead of the start's cone.
@numba.njit(cache=True, nogil=True)
def _maximise_kernel(vertices, all_verts, all_normals, cone_verts, cone_normals, cos_cone, u0, value0, step,
                     evals, fatol, rows, ring, solve, xatol):
    n_ring = ring.shape[0]
    best_u, best = u0.copy(), value0
    centre, value, h, used, pending = u0.copy(), value0, step, 0, False
    vals7 = np.empty(n_ring + 1)
    while used + n_ring + pending <= evals and h > xatol:
        basis = _bases(centre.reshape(1, 3))[0]
        count = n_ring + (1 if pending else 0)
        dirs = np.empty((count, 3))
        q0 = 0
        if pending:
            dirs[0] = centre
            q0 = 1
        for q in range(n_ring):
            for c in range(3):
                dirs[q0 + q, c] = centre[c] + (h * ring[q, 0] * basis[c, 0] + h * ring[q, 1] * basis[c, 1])
        chord = 0.0  # the largest |dir - centre|: the round's cone
        inside = True
        for q in range(count):
            nrm = math.sqrt(dirs[q, 0] ** 2 + dirs[q, 1] ** 2 + dirs[q, 2] ** 2)
            for c in range(3):
                dirs[q, c] /= nrm
            d2 = (dirs[q, 0] - centre[0]) ** 2 + (dirs[q, 1] - centre[1]) ** 2 + (dirs[q, 2] - centre[2]) ** 2
            chord = max(chord, math.sqrt(d2))
            inside &= dirs[q, 0] * u0[0] + dirs[q, 1] * u0[1] + dirs[q, 2] * u0[2] >= cos_cone
        # the margin keeps every dropped edge's n · u at least 1e-9 from zero, beyond round-off
        if inside:
            nrm_k, ev_k = _cone_kernel(cone_normals, cone_verts, centre, chord + 1e-9)
        else:
            nrm_k, ev_k = _cone_kernel(all_normals, all_verts, centre, chord + 1e-9)
        vals = _shadow_areas_kernel(vertices, ev_k, nrm_k, dirs, _bases(dirs), rows)
        used += count
        if pending:
            value = vals[0]
            pending = False
            if value > best:
                best_u, best = centre.copy(), value
        i = 0
        for q in range(1, n_ring):
            if vals[q0 + q] > vals[q0 + i]:
                i = q
        vi = vals[q0 + i]
        if vi > best:
            best_u, best = dirs[q0 + i].copy(), vi
        # coefficients in units of h: q(t) = c0 + g·t + ½ tᵀ H t, t = offset / h
        vals7[0] = value
        vals7[1:] = vals[q0:]
        cf = solve @ vals7
        ha, hb, hd = 2.0 * cf[3], cf[4], 2.0 * cf[5]
        # H's larger eigenvalue, as numpy.linalg.eigvalsh's: both negative <=> H negative definite
        if 0.5 * (ha + hd) + math.sqrt((0.5 * (ha - hd)) ** 2 + hb * hb) < 0:
            det = ha * hd - hb * hb
            t0 = -(hd * cf[1] - hb * cf[2]) / det
            t1 = -(ha * cf[2] - hb * cf[1]) / det
            norm = math.hypot(t0, t1)
            if norm > 2.0:
                t0 *= 2.0 / norm
                t1 *= 2.0 / norm
                norm = 2.0
            peak = np.empty(3)
            for c in range(3):
                peak[c] = centre[c] + h * (basis[c, 0] * t0 + basis[c, 1] * t1)
            pn = math.sqrt(peak[0] ** 2 + peak[1] ** 2 + peak[2] ** 2)
            centre = peak / pn
            pending = True
            h = min(h / 4.0, 2.0 * norm * h) if norm > 0 else h / 4.0
            continue
        if vi > value + fatol:
            centre, value = dirs[q0 + i].copy(), vi
        else:
            h /= 2.0
    return best_u, best


_RING = 6  # directions per round of the compass search
_XATOL = 3e-3  # rad: a direction this close costs ~1e-5 of the shadow area


@dataclasses.dataclass(frozen=True)
class _Options:
    directions: int = 128
    candidates: int = 2
    refine_evals: int = 40
    scanlines: int = 512


def _distinct_best(values: np.ndarray, grid: np.ndarray, count: int, min_angle: float) -> list[int]:
    """Indices of the `count` best lattice directions at least `min_angle` apart (separate maxima)."""
    chosen: list[int] = []
    for i in np.argsort(values)[::-1]:
        # |cos| because u and -u are one viewing axis
        if all(abs(float(grid[i] @ grid[j])) < math.cos(min_angle) for j in chosen):
            chosen.append(int(i))
            if len(chosen) == count:
                break
    return chosen


@numba.njit(cache=True, nogil=True)
def _binned_normals(area_normals, bins=12):
    """Area normals summed over cube-map bins of their direction (6 bins² cells), shape (K, 3).

    Cauchy's sum is linear in the faces, and faces in one cell (normals within ~90°/bins of each
    other) add almost without cancelling, so ranking the lattice costs K ≤ 6 bins² rows instead of
    one per face. (A compiled loop: the NumPy version's fancy indexing cost ~2 ms a particle.)
    """
    out = np.zeros((6 * bins * bins, 3))
    for q in range(area_normals.shape[0]):
        # scalars, not a row view per face (the views cost more than the arithmetic)
        n0, n1, n2 = area_normals[q, 0], area_normals[q, 1], area_normals[q, 2]
        major = 0  # the largest |component|, the first of equals
        if abs(n1) > abs(n0):
            major = 1
        if abs(n2) > abs((n0, n1)[major]):
            major = 2
        nm, na, nb = (n0, n1, n2) if major == 0 else ((n1, n2, n0) if major == 1 else (n2, n0, n1))
        m = abs(nm)
        if not m > 0:
            continue
        side = major * 2 + (1 if nm > 0 else 0)
        # the two minor coordinates over the major one lie in [-1, 1]
        c0 = min(int((na / m + 1.0) * 0.5 * bins), bins - 1)
        c1 = min(int((nb / m + 1.0) * 0.5 * bins), bins - 1)
        key = (side * bins + c0) * bins + c1
        out[key, 0] += n0
        out[key, 1] += n1
        out[key, 2] += n2
    used = 0
    for key in range(out.shape[0]):
        if out[key, 0] != 0 or out[key, 1] != 0 or out[key, 2] != 0:
            out[used] = out[key]
            used += 1
    return out[:used].copy()


@numba.njit(cache=True, nogil=True)
def _cauchy(normals, grid):
    """½ Σ_f |a_f n_f · u| for the area normals (K, 3) and each direction of grid (D, 3), shape (D,).
    (A compiled loop: NumPy's product, abs and strided sum over a (K, D) temporary cost ~0.4 ms.)"""
    out = np.zeros(grid.shape[0])
    for q in range(normals.shape[0]):
        n0, n1, n2 = normals[q, 0], normals[q, 1], normals[q, 2]
        for d in range(grid.shape[0]):
            out[d] += abs(n0 * grid[d, 0] + n1 * grid[d, 1] + n2 * grid[d, 2])
    return 0.5 * out


def _cone_edges(surface: _Surface, u0: np.ndarray, angle: float) -> _Surface:
    """The part of `surface` that holds every contour edge for the directions within `angle` of u0.

    For a unit face normal n and |u - u0| ≤ r = 2 sin(angle / 2), n · u differs from n · u0 by at
    most r, so an edge whose two faces both have n · u0 > r (or both < -r) is never a contour
    edge in that cone. Dropping those edges (about 1 - r of them on a smooth surface) makes each
    shadow evaluation of the refinement several times cheaper and changes no result.
    """
    normals, verts = _cone_kernel(surface.edge_normals, surface.edge_verts, u0, 2.0 * math.sin(angle / 2.0))
    return dataclasses.replace(surface, edge_normals=normals, edge_verts=verts)


@numba.njit(cache=True, nogil=True)
def _cone_kernel(en, ev, u0, r):
    """`_cone_edges`' selection in one pass (the NumPy masks and copies cost ~1 ms a call)."""
    n_edges = ev.shape[0]
    keep = np.empty(n_edges, dtype=np.bool_)
    count = 0
    for e in range(n_edges):
        c0 = u0[0] * en[0, 0, e] + u0[1] * en[0, 1, e] + u0[2] * en[0, 2, e]
        c1 = u0[0] * en[1, 0, e] + u0[1] * en[1, 1, e] + u0[2] * en[1, 2, e]
        keep[e] = not ((c0 > r and c1 > r) or (c0 < -r and c1 < -r))
        count += keep[e]
    normals = np.empty((2, 3, count))
    verts = np.empty((count, 2), dtype=ev.dtype)
    q = 0
    for e in range(n_edges):
        if keep[e]:
            for side in range(2):
                for c in range(3):
                    normals[side, c, q] = en[side, c, e]
            verts[q, 0], verts[q, 1] = ev[e, 0], ev[e, 1]
            q += 1
    return normals, verts


def _max_projection(surface: _Surface, opt: _Options) -> tuple[float, float, np.ndarray]:
    """(A_p, P_p, u): the largest shadow over all directions, its outline perimeter and direction."""

    grid = _lattice(opt.directions)
    # Cauchy's formula on the mesh's faces: the shadow area for a convex grain, an upper bound
    # (overlapping layers counted twice) otherwise. It only ranks the lattice directions; the
    # refinement below maximises the true shadow area.
    normals = _binned_normals(surface.area_normals)
    values = _cauchy(normals, grid)
    step = math.sqrt(2.0 * math.pi / opt.directions)  # the lattice spacing, radians
    starts = grid[_distinct_best(values, grid, opt.candidates, 2.0 * step)]
    areas0 = _shadow_areas(surface, starts, opt.scanlines)
    best_u, best_area = grid[0], -1.0
    for start, area0 in zip(starts, areas0):
        u, area = start, float(area0)
        if opt.refine_evals > 0:
            # the search stays within ~step of its start (its rings shrink from step / 2), so the
            # edges that can be contours within 2 steps serve every ring; beyond, the whole surface
            cone = _cone_edges(surface, start, 2.0 * step)
            # the area moves in steps of ~1e-5 as scan lines cross vertices: stop just above that noise
            u, area = _maximise(surface, cone, math.cos(2.0 * step), start, area, step / 2, opt.refine_evals,
                                1e-5 * area0, opt.scanlines)
        if area > best_area:
            best_u, best_area = u, area
    p0, p1 = _contour(surface, best_u)
    return best_area, _outline_perimeter(p0, p1), best_u


def _flying_edges(values: np.ndarray, level: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The level-`level` surface of a grid by VTK's flying edges: vertices (V, 3) in grid-index
    coordinates (axis order of `values`) and faces (F, 3).

    The same linear interpolation on the grid's edges as skimage's marching cubes, 3-4x faster
    (2.5 against 9.4 ms CPU on a 53³ avatar grid, 100 bench avatars): on those, and on 600
    random metaballs at resolutions 16-64, its meshes passed or failed `_closed_surface` exactly
    when skimage's did, with volumes and areas equal to 2e-7. VTK came with PoreSpy (pyvista);
    only the two modules needed are imported (~0.7 s once per process).
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkFiltersCore import vtkFlyingEdges3D

    grid = np.ascontiguousarray(values, dtype=np.float32)
    image = vtkImageData()
    image.SetDimensions(grid.shape[2], grid.shape[1], grid.shape[0])  # VTK's x runs fastest
    image.GetPointData().SetScalars(numpy_to_vtk(grid.reshape(-1), deep=False))
    mesher = vtkFlyingEdges3D()
    mesher.SetInputData(image)
    mesher.SetValue(0, float(level))
    mesher.ComputeNormalsOff()
    mesher.ComputeGradientsOff()
    mesher.ComputeScalarsOff()
    mesher.Update()
    out = mesher.GetOutput()
    if out.GetNumberOfPoints() == 0:
        raise ValueError("no surface at this level")
    verts = vtk_to_numpy(out.GetPoints().GetData())[:, ::-1].astype(np.float64)
    faces = vtk_to_numpy(out.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    return verts, faces


@dataclasses.dataclass(frozen=True)
class _Avatar:
    """A metaball's arrays as plain NumPy: what the feature workers are sent, so that unpickling it
    imports neither JAX (the `mbgen.Metaball` pytree) nor trimesh."""

    k: np.ndarray
    centers: np.ndarray


def _avatar(obj, where: str) -> _Avatar | None:
    """`obj` as an `_Avatar` when it is one or an `mbgen.Metaball` (if mbgen.metaball was never
    imported, `obj` cannot be a Metaball), else None."""
    if isinstance(obj, _Avatar):
        return obj
    metaball = sys.modules.get("mbgen.metaball")
    if metaball is not None and isinstance(obj, metaball.Metaball):
        if np.ndim(obj.k) != 1:
            raise ValueError(f"{where}: a batch of metaballs; use shape_features_many")
        return _Avatar(np.asarray(obj.k), np.asarray(obj.centers))
    return None


def _as_surface(obj, where: str, resolution: int = 48) -> _Surface:
    if isinstance(obj, _Surface):
        return obj
    avatar = _avatar(obj, where)
    if avatar is not None:
        from mbgen.grid import metaball_grid

        # bounds instead of values away from the surface: the same mesh (`mbgen.grid._bounded_field`)
        values, origin, spacing = metaball_grid(avatar.k, avatar.centers, resolution=resolution, exact=False)
        # marching cubes' own indexed vertices: the surface check below needs no trimesh mesh
        # (its vertex merging and volume cost ~40 ms an avatar and change no feature)
        try:
            verts, faces = _flying_edges(values)
            return _closed_surface(verts * spacing + origin, faces, where)
        except ValueError:
            from skimage import measure

            # skimage's Lewiner marching cubes, the reference: it says why a surface is bad
            verts, faces, _, _ = measure.marching_cubes(values, level=1.0)
        return _closed_surface(verts * spacing + origin, faces, where)
    trimesh = sys.modules.get("trimesh")
    if trimesh is not None and isinstance(obj, trimesh.Trimesh):
        return _closed_surface(obj.vertices, obj.faces, where)
    if isinstance(obj, (tuple, list)) and len(obj) == 2:
        import trimesh

        v, f = obj
        if not np.all(np.isfinite(np.asarray(v, dtype=np.float64))):
            raise ValueError(f"{where}: vertices contain NaN or infinite values")
        # merge duplicated vertices (triangle soups from STL files) before checking the topology
        m = trimesh.Trimesh(vertices=np.asarray(v, dtype=np.float64), faces=np.asarray(f), process=True, validate=False)
        return _closed_surface(m.vertices, m.faces, where)
    raise ValueError(f"{where}: expected a trimesh.Trimesh, (vertices, faces) or mbgen.Metaball, got {type(obj).__name__}")


def shape_features(
    mesh,
    *,
    resolution: int = 48,
    directions: int = 128,
    candidates: int = 2,
    refine_evals: int = 40,
    scanlines: int = 512,
    details: bool = False,
) -> dict[str, float]:
    """The seven shape features of one particle (SPEC §5; paper §3.2, Eqs. 3-6).

    Parameters
    ----------
    mesh : trimesh.Trimesh, tuple (vertices (V, 3), faces (F, 3)) or mbgen.Metaball
        A closed, 2-manifold, consistently wound triangle mesh (inward winding is flipped), or a
        metaball avatar, meshed at `resolution` on the grid of `mbgen.mesh_metaball` (by VTK's flying
        edges; skimage's marching cubes where that surface fails the checks).
    resolution : int
        Marching-cubes cells along the longest side when `mesh` is a metaball.
    directions : int
        Viewing directions on the half sphere for the search of the largest projection.
    candidates : int
        Separate best lattice directions refined locally.
    refine_evals : int
        Evaluations of the true shadow area per candidate in the Nelder–Mead refinement.
    scanlines : int
        Rows across the shadow when integrating its area.
    details : bool
        Also return L_s, L_i, L_l, A_p, P_p and the viewing direction u of the largest shadow.

    Returns
    -------
    dict
        ``A`` (length²), ``V`` (length³), ``CSF``, ``Dn`` (length), ``Ds`` (length), ``Dns``,
        ``phi``, ``C``, in the length unit of the mesh; see the module docstring for formulas.

    Raises
    ------
    ValueError
        For a mesh that is open, non-manifold, inconsistently wound, flat, or has bad values.

    References
    ----------
    Paper Eq. 3 (CSF), Eq. 4 (D_s), Eq. 5 (φ), Eq. 6 (C); SPEC §5.
    """
    opt = _Options(directions, candidates, refine_evals, scanlines)
    _check_options(opt)
    return _features(_as_surface(mesh, "mesh", resolution), opt, details)


def _check_options(opt: _Options) -> None:
    if opt.directions < 8 or opt.candidates < 1 or opt.scanlines < 16 or opt.refine_evals < 0:
        raise ValueError(
            f"shape_features: need directions >= 8, candidates >= 1, scanlines >= 16 and "
            f"refine_evals >= 0; got {dataclasses.asdict(opt)}"
        )


def sphericity(volume: float, area: float) -> float:
    """Wadell's sphericity (Eq. 5): the area of the sphere of the same volume over the area."""
    return math.pi ** (1.0 / 3.0) * (6.0 * volume) ** (2.0 / 3.0) / area


def _features(surface: _Surface, opt: _Options, details: bool) -> dict[str, float]:
    area, volume = surface.area, surface.volume
    lengths = np.sort(_extents(surface.vertices, surface.axes))
    if lengths[0] <= 1e-6 * lengths[2]:
        raise ValueError(f"mesh is flat: principal extents {lengths.tolist()}")
    a_p, p_p, u = _max_projection(surface, opt)
    dn = (6.0 * volume / math.pi) ** (1.0 / 3.0)
    ds = math.sqrt(4.0 * a_p / math.pi)
    out = {
        "A": area,
        "V": volume,
        "CSF": float(lengths[0] / math.sqrt(lengths[1] * lengths[2])),
        "Dn": dn,
        "Ds": ds,
        "Dns": dn / ds,
        "phi": sphericity(volume, area),
        "C": math.pi * ds / p_p,
    }
    if details:
        u = u if u[np.argmax(np.abs(u))] > 0 else -u  # one sign per axis of view
        out.update(dict(zip(DETAILS, [*lengths.tolist(), a_p, p_p, *u.tolist()])))
    return out


# what `mesh_measures` gives per avatar: the rows of `_one` without options (no shadow search)
MEASURES = ("A", "V", "L_s", "L_i", "L_l")


def _measures(surface: _Surface) -> dict[str, float]:
    return dict(zip(MEASURES, [surface.area, surface.volume, *np.sort(_extents(surface.vertices, surface.axes))]))


def _one(item, index: int, resolution: int, opt: _Options | None, details: bool, errors: str) -> dict[str, float]:
    """One particle's row: its features, or with `opt` None its `MEASURES` alone."""
    where = f"particle {index}"
    try:
        surface = _as_surface(item, where, resolution)
        return _measures(surface) if opt is None else _features(surface, opt, details)
    except ValueError as exc:
        if errors == "raise":
            if str(exc).startswith(f"{where}:"):  # the mesh checks name it already
                raise
            raise ValueError(f"{where}: {exc}") from exc
        keys = MEASURES if opt is None else FEATURES + (DETAILS if details else ())
        return {**{key: math.nan for key in keys}, "error": str(exc)}


def _chunk(args):
    items, start, resolution, opt, details, errors = args
    return [_one(it, start + i, resolution, opt, details, errors) for i, it in enumerate(items)]


def _items(particles, start: int = 0) -> list:
    """`particles` as a list of meshes and `_Avatar`s; `start`: the first one's index in messages."""
    from mbgen.metaball import AvatarSet, Metaball

    if isinstance(particles, AvatarSet):
        # physical size: undo the fit's scaling (translation does not change any feature)
        particles = particles.physical()
    elif isinstance(particles, Metaball) and np.ndim(particles.k) == 2:
        particles = [Metaball(k=particles.k[i], centers=particles.centers[i]) for i in range(len(particles.k))]
    return [_avatar(p, f"particle {start + i}") or p for i, p in enumerate(particles)]


def shape_features_many(
    particles,
    *,
    resolution: int = 48,
    directions: int = 128,
    candidates: int = 2,
    refine_evals: int = 40,
    scanlines: int = 512,
    details: bool = False,
    workers: int = 1,
    errors: str = "raise",
    names: Sequence[str] | None = None,
    progress: bool = False,
):
    """Shape features of many particles as a table, in parallel worker processes.

    Parameters
    ----------
    particles : mbgen.AvatarSet, batched mbgen.Metaball, or iterable of meshes / metaballs
        An AvatarSet is measured in physical size (k·scale², centers·scale).
    resolution, directions, candidates, refine_evals, scanlines, details
        As in `shape_features`.
    workers : int
        Processes measuring at once: this one and workers - 1 spawned ones (spawned, because JAX
        is not fork-safe); 1 measures in this process alone.
    errors : {"raise", "nan"}
        What a particle that cannot be measured (open mesh, empty metaball) gives: an error, or a
        row of NaN with the reason in an ``error`` column.
    names : sequence of str, optional
        Row index; an AvatarSet's names by default.
    progress : bool
        Show the pipeline's progress bar.

    Returns
    -------
    pandas.DataFrame
        One row per particle, columns `FEATURES` (then the details, then ``error`` when
        `errors="nan"`), index `names`.

    Raises
    ------
    ValueError
        For an empty population, bad options, or (with errors="raise") a particle that cannot be
        measured; the message names the particle.
    """
    return _tables(particles, None, resolution=resolution, directions=directions, candidates=candidates,
                   refine_evals=refine_evals, scanlines=scanlines, details=details, workers=workers, errors=errors,
                   names=names, progress=progress)[0]


def shape_features_alongside(particles, alongside, **options):
    """`shape_features_many` of `particles` and of the particles that `alongside()` returns, with
    `alongside` run in this process while the spawned workers (``workers`` > 1) measure `particles`.

    For a caller with single-core work to do before it knows all it will measure: the evaluate
    stage draws its baselines while the clones' features are measured on the other cores. Options
    as in `shape_features_many` (``names`` names `particles` only).

    Returns
    -------
    (pandas.DataFrame, pandas.DataFrame)
        The tables of `particles` and of what `alongside` returned (indexed by position; empty
        when it returned nothing).
    """
    return _tables(particles, alongside, **options)


def _tables(particles, alongside, *, resolution: int = 48, directions: int = 128, candidates: int = 2,
            refine_evals: int = 40, scanlines: int = 512, details: bool = False, workers: int = 1,
            errors: str = "raise", names: Sequence[str] | None = None, progress: bool = False):
    import pandas as pd

    from mbgen.metaball import AvatarSet

    if errors not in ("raise", "nan"):
        raise ValueError(f"errors must be 'raise' or 'nan', got {errors!r}")
    if names is None and isinstance(particles, AvatarSet):
        names = particles.names
    items = _items(particles)
    if not items:
        raise ValueError("shape_features_many: the population is empty; nothing to measure")
    if names is not None and len(names) != len(items):
        raise ValueError(f"shape_features_many: {len(names)} names for {len(items)} particles")
    opt = _Options(directions, candidates, refine_evals, scanlines)
    _check_options(opt)
    rows, extra = _run_chunks(items, resolution, opt, details, errors, workers, progress, alongside)
    table = _table(rows, names if names is not None else range(len(items)), details, errors)
    return table, _table(extra, range(len(extra)), details, errors) if extra else pd.DataFrame()


def _table(rows, names, details: bool, errors: str):
    """The feature table of `_run_chunks`' rows: columns `FEATURES` (the details, ``error`` with
    errors="nan"), index `names`."""
    import pandas as pd

    columns = list(FEATURES) + (list(DETAILS) if details else [])
    df = pd.DataFrame(rows)
    if errors == "nan":
        if "error" not in df:
            df["error"] = None
        columns.append("error")
    df = df.reindex(columns=columns)
    df.index = pd.Index(list(names), name="name")
    return df


def mesh_measures(desc, *, resolution: int = 48, errors: str = "raise", workers: int = 1) -> np.ndarray:
    """Surface area, volume and principal extents of metaball descriptors (N, n, 4) = (k, x, y, z) per
    control point, shape (N, 5) = `MEASURES` = (A, V, L_s, L_i, L_l), from the same mesh as
    `shape_features` at `resolution` (in the descriptors' units; L_s ≤ L_i ≤ L_l along the solid's
    principal axes, from which CSF = L_s / sqrt(L_i L_l)).

    Without the search for the largest shadow (most of `shape_features`' cost; 100 Ottawa-like
    avatars in 8 s on one core, the first call's compilation included). An avatar that cannot be
    meshed raises (errors="raise") or gets NaN (errors="nan"), as in `shape_features_many`, whose
    process pool `workers` > 1 shares the avatars with (this process and workers - 1 spawned ones).

    Raises
    ------
    ValueError
        For descriptors of the wrong shape, or (errors="raise") an avatar that cannot be meshed (the
        message names it).
    """
    desc = np.asarray(desc, dtype=np.float64)
    if desc.ndim != 3 or desc.shape[-1] != 4:
        raise ValueError(f"mesh_measures: descriptors must have shape (N, n, 4), got {desc.shape}")
    if errors not in ("raise", "nan"):
        raise ValueError(f"mesh_measures: errors must be 'raise' or 'nan', got {errors!r}")
    if int(workers) < 1:
        raise ValueError(f"mesh_measures: workers must be >= 1, got {workers}")
    if not len(desc):
        return np.empty((0, len(MEASURES)))
    items = [_Avatar(d[:, 0], d[:, 1:]) for d in desc]
    rows, _ = _run_chunks(items, resolution, None, False, errors, int(workers), False)
    return np.array([[row[key] for key in MEASURES] for row in rows], dtype=np.float64)


def sphericities(desc, *, resolution: int = 48, errors: str = "raise", workers: int = 1) -> np.ndarray:
    """Sphericity φ (Eq. 5) of metaball descriptors (N, n, 4), shape (N,): the same mesh and the same φ
    as `shape_features` at `resolution`, from the surface's area and volume alone (`mesh_measures`,
    whose errors= and workers= it takes; NaN where that is NaN)."""
    m = mesh_measures(desc, resolution=resolution, errors=errors, workers=workers)
    return np.array([sphericity(v, a) if np.isfinite(a) else np.nan for a, v in m[:, :2]])


def _init_worker() -> None:
    # one BLAS thread per worker: the workers already fill the cores, and oversubscribed BLAS
    # threads made the small matrix products here several times slower
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def _run_chunks(items, resolution, opt, details, errors, workers, progress, alongside=None):
    """The rows of `items`, and of the items `alongside()` returns (measured after them; [] without
    it): (rows, extra rows). With workers > 1, `alongside` runs in this process while the spawned
    workers measure `items`."""
    from mbgen.progress import progress as bar

    size = 16  # particles per task: large enough to hide the pickling, small enough to balance

    def tasks_of(batch, offset):
        return [(batch[s : s + size], offset + s, resolution, opt, details, errors) for s in range(0, len(batch), size)]

    tasks = tasks_of(items, 0)
    if workers <= 1 or (len(tasks) == 1 and alongside is None):
        tasks += tasks_of(_items(alongside(), len(items)) if alongside is not None else [], len(items))
        rows = []
        for t in bar(tasks, desc="shape features", enabled=progress):
            rows += _chunk(t)
        return rows[: len(items)], rows[len(items) :]
    from threadpoolctl import threadpool_limits

    from mbgen.workers import process_pool

    # Every task is queued for the workers - 1 spawned processes, which take them from the front;
    # the calling process takes from the back those that no worker has started (a queued future
    # cancels until a worker picks it up), so the two ends meet wherever the load puts them. The
    # caller would otherwise only wait, and each spawned worker pays its start-up (the imports, VTK,
    # loading numba's ~20 cached kernels: ~1.5-2.5 s of CPU, a tenth of 1,000 avatars' features on 2
    # cores; issue #17). `alongside` is the caller's own work meanwhile (the evaluate stage draws its
    # baselines, one core, while the clones are measured on the other).
    with bar(None, desc="shape features", total=len(tasks), enabled=progress) as shown, \
            process_pool(workers - 1, initializer=_init_worker) as pool:
        futures = []

        def queue(more):
            for t in more:
                fut = pool.submit(_chunk, t)
                fut.add_done_callback(lambda f: f.cancelled() or shown.update(1))
                futures.append(fut)

        try:
            queue(tasks)
            extra = []
            if alongside is not None:  # with this process's BLAS threads, as when called on its own
                extra = _items(alongside(), len(items))
                more = tasks_of(extra, len(items))
                tasks += more
                shown.total = len(tasks)
                queue(more)
            # an error is raised for the first failing task in order, wherever it was measured, so
            # that the particle an error names does not depend on which process got there first; after
            # its own error this process goes on with the earlier tasks, which may hold an earlier one
            results = [None] * len(tasks)
            with threadpool_limits(1):
                for j in range(len(tasks) - 1, -1, -1):
                    if not futures[j].cancel():
                        break
                    try:
                        results[j] = _chunk(tasks[j])
                    except ValueError as exc:
                        results[j] = exc
                    shown.update(1)
            for j, fut in enumerate(futures):
                if results[j] is None:
                    results[j] = fut.result()
                elif isinstance(results[j], ValueError):
                    raise results[j]
        finally:
            for fut in futures:  # after an error, the pool's shutdown would otherwise run them all
                fut.cancel()
    rows = [row for chunk in results for row in chunk]
    return rows[: len(items)], rows[len(items) :]
