"""Voxel masks of closed meshes: exact inside tests at voxel centres, and partial-volume fractions.

Voxel (i, j, k) has its centre at ``origin + (i, j, k) * voxel_size``; array axes follow mesh
coordinate axes (axis 0 = x[:, 0]). Hand-written rather than trimesh's voxelizers because those
mark surface voxels and flood-fill (a surface-thick error of one voxel, too coarse for partial
volume), while ray parity at voxel centres is exact and vectorises over all triangles at once.
"""

from __future__ import annotations

import numpy as np
import trimesh

__all__ = ["column_extent", "grain_mask", "voxel_fraction", "voxelize"]

# Rays pass a tiny irrational offset away from grid lines so that a ray through a shared edge or
# vertex of the mesh (which would be counted twice) has probability ~0.
_JITTER = np.array([np.sqrt(2.0), np.sqrt(3.0)]) * 1e-6


def _crossings(mesh, voxel_size, origin, shape):
    """Where the rays along axis 0 through voxel-centre columns (j, k) cross the mesh surface.

    Returns (j, k, x0): column indices and the crossing's axis-0 position in grid units.
    """
    h = float(voxel_size)
    origin = np.asarray(origin, dtype=float)
    tri = (np.asarray(mesh.triangles, dtype=float) - origin) / h  # grid units
    p = tri[:, :, 1:] - _JITTER
    lo = np.ceil(p.min(axis=1)).astype(np.int64)
    hi = np.floor(p.max(axis=1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.array(shape[1:]) - 1)
    width = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    counts = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0) * width
    total = int(counts.sum())
    if not total:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    t = np.repeat(np.arange(len(tri)), counts)
    off = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    j = lo[t, 0] + off // width[t]
    k = lo[t, 1] + off % width[t]
    # barycentric coordinates of the ray (j, k) in the projected triangle
    a, b, c = p[t, 0], p[t, 1], p[t, 2]
    v0, v1 = b - a, c - a
    q = np.stack([j, k], axis=1) - a
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (q[:, 0] * v1[:, 1] - q[:, 1] * v1[:, 0]) / den
        r = (v0[:, 0] * q[:, 1] - v0[:, 1] * q[:, 0]) / den
        hit = (den != 0) & (s >= 0) & (r >= 0) & (s + r <= 1)
    t, j, k, s, r = t[hit], j[hit], k[hit], s[hit], r[hit]
    x0 = tri[t, 0, 0] + s * (tri[t, 1, 0] - tri[t, 0, 0]) + r * (tri[t, 2, 0] - tri[t, 0, 0])
    return j, k, x0


def column_extent(mesh: trimesh.Trimesh, voxel_size: float, origin, shape) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest axis-0 surface crossing of each voxel-centre column, in grid units.

    The exact (continuous) bottom and top of a closed mesh over a grid of columns: what a packing
    needs so that grains touch without overlapping, finer than whole voxels.

    Parameters
    ----------
    mesh, voxel_size, origin, shape
        As for `voxelize` (only shape[1:] is used for the columns).

    Returns
    -------
    bottom, top : ndarray of float64, shape shape[1:]
        Axis-0 positions in grid units (voxel index coordinates); NaN where a column misses the mesh.
    """
    shape = tuple(int(s) for s in shape)
    j, k, x0 = _crossings(mesh, voxel_size, origin, (1,) + shape[1:])
    bottom = np.full(shape[1:], np.inf)
    top = np.full(shape[1:], -np.inf)
    np.minimum.at(bottom, (j, k), x0)
    np.maximum.at(top, (j, k), x0)
    miss = ~np.isfinite(bottom)
    bottom[miss] = np.nan
    top[miss] = np.nan
    return bottom, top


def voxelize(mesh: trimesh.Trimesh, voxel_size: float, origin, shape) -> np.ndarray:
    """Boolean mask of the voxel centres inside a closed mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        A closed (watertight) triangle mesh, in the same length unit as `voxel_size`.
    voxel_size : float
        Voxel edge length.
    origin : array_like of shape (3,)
        Centre of voxel (0, 0, 0).
    shape : tuple of 3 ints
        Shape of the returned grid.

    Returns
    -------
    ndarray of bool, shape `shape`
    """
    shape = tuple(int(s) for s in shape)
    j, k, x0 = _crossings(mesh, voxel_size, origin, shape)
    delta = np.zeros((shape[0] + 1,) + shape[1:], dtype=np.int32)
    if x0.size:
        # voxel centres above the crossing switch parity; below the grid all switch, above none
        i = np.clip(np.ceil(x0), 0, shape[0]).astype(np.int64)
        np.add.at(delta, (i, j, k), 1)
    return (np.cumsum(delta[:-1], axis=0) & 1).astype(bool)


def voxel_fraction(mesh: trimesh.Trimesh, voxel_size: float, origin, shape, *, supersample: int = 3) -> np.ndarray:
    """Fraction of each voxel inside a closed mesh (partial volume), from supersample³ sub-voxels.

    Returns
    -------
    ndarray of float32, shape `shape`, values in [0, 1]
    """
    s = int(supersample)
    if s <= 1:
        return voxelize(mesh, voxel_size, origin, shape).astype(np.float32)
    h = float(voxel_size) / s
    # sub-voxel centres lie symmetrically around each voxel centre
    sub_origin = np.asarray(origin, dtype=float) - 0.5 * (s - 1) * h
    fine = voxelize(mesh, h, sub_origin, tuple(n * s for n in shape))
    n0, n1, n2 = shape
    return fine.reshape(n0, s, n1, s, n2, s).mean(axis=(1, 3, 5), dtype=np.float32)


def grain_mask(mesh: trimesh.Trimesh, voxel_size: float, *, pad: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A grain's voxel mask on a grid aligned to multiples of `voxel_size`, with `pad` empty voxels.

    Returns
    -------
    mask : ndarray of bool, shape (n0, n1, n2)
    origin : ndarray of shape (3,)
        Position of the centre of voxel (0, 0, 0), in mesh units.
    """
    h = float(voxel_size)
    lo = np.floor(mesh.bounds[0] / h) - pad
    hi = np.ceil(mesh.bounds[1] / h) + pad
    shape = tuple((hi - lo + 1).astype(int))
    origin = lo * h
    return voxelize(mesh, h, origin, shape), origin
