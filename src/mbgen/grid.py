"""The metaball field f^(-1/2) on regular grids, in plain NumPy and numba, without JAX.

Meshing (`mbgen.metaball.mesh_metaball`), the shape features' meshes (`mbgen.features`), generation's
validity check and the exports all read a solid from these grids. The module imports neither JAX
nor trimesh, so the feature workers that `mbgen.shape_features_many` spawns start in well under a
second instead of paying JAX's ~3 s import each (issue #17).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["metaball_grid", "occupied_box", "radius_field_on_grid"]


def radius_field_on_grid(k, centers, origin, spacing, shape) -> np.ndarray:
    """f^(-1/2) of one metaball on a regular grid: the one grid evaluation of the field.

    Meshing (`mbgen.metaball.mesh_metaball`), generation's validity check (`mbgen.generate.solid_grids`)
    and the exports' signed-distance grids all read the solid from it; the solid is the nodes with
    values <= 1.

    Parameters
    ----------
    k : ndarray of shape (n,)
    centers : ndarray of shape (n, 3)
    origin : (3,) float
        Position of node (0, 0, 0); node (i, j, l) sits at origin + spacing · (i, j, l).
    spacing : float
    shape : (3,) int

    Returns
    -------
    ndarray of float32, shape `shape`

    Notes
    -----
    The grid is separable: |x - x_i|² = (x - x_i)² + (y - y_i)² + (z - z_i)², each term a 1-D
    array, so `_separable_field` adds, divides and accumulates in one compiled pass over the
    grid per control point (vectorised along the last axis). `mbgen.metaball._radius_field`
    on a flattened grid stays the reference (tests compare the two).
    """
    dtype = np.float32  # the f^(-1/2) level set needs no more precision than the grid spacing
    k = np.asarray(k, dtype=np.float64)
    centers = np.asarray(centers, dtype=np.float64)
    shape = tuple(int(s) for s in shape)
    axes = [np.asarray(origin[i] + spacing * np.arange(shape[i]), dtype=np.float64) for i in range(3)]
    # squared offsets per axis and control point, shape (n, side); float64 before the cast keeps
    # far-off grids (large translations) from losing digits to cancellation
    d2 = [np.ascontiguousarray(((axes[i][None, :] - centers[:, i : i + 1]) ** 2).astype(dtype)) for i in range(3)]
    return _separable_field(k.astype(dtype), *d2)


# Written out (numba, installed with PoreSpy) rather than as NumPy or XLA array code: the NumPy
# loop makes four passes over the grid per control point (two adds, a divide, an accumulate), and
# XLA's fused scan (jax.lax.scan over the points, used until 2026-12-17) compiled once per grid
# shape, so shapes had to be padded to buckets; this loop takes any shape with one compile and
# ran 1.8x faster than the scan on the 53³ meshing grid (same process, `bench mesh_grid`).
# fastmath without its no-inf/no-NaN promises (a node on a control point overflows to inf) lets
# LLVM use fast reciprocals in the divides, vectorised along the last axis; each node still sums its
# control points in order.
@numba.njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "afn"})
def _separable_field(k, dx2, dy2, dz2):
    """f^(-1/2) on the grid of the squared axis offsets dx2 (n, X), dy2 (n, Y), dz2 (n, Z), float32.

    A node exactly on a control point gets r² clamped to the smallest normal float: a huge
    (possibly infinite) field, f^(-1/2) = 0, inside.
    """
    m, nx = dx2.shape
    ny, nz = dy2.shape[1], dz2.shape[1]
    tiny = np.float32(np.finfo(np.float32).tiny)
    out = np.empty((nx, ny, nz), np.float32)
    acc = np.empty(nz, np.float32)
    for i in range(nx):
        for j in range(ny):
            acc[:] = 0
            for p in range(m):
                b = dx2[p, i] + dy2[p, j]
                kp = k[p]
                for l in range(nz):
                    acc[l] += kp / max(b + dz2[p, l], tiny)
            for l in range(nz):
                out[i, j, l] = np.float32(1.0) / np.sqrt(acc[l])
    return out


def metaball_grid(k, centers, *, resolution: int = 64, coarse: int = 24):
    """The grid `mbgen.metaball.mesh_metaball` meshes: (values of f^(-1/2) on an (N, N, N) grid, origin (3,), spacing),
    N = resolution + 5, found in the two passes described there."""
    k = np.asarray(k)
    centers = np.asarray(centers)
    if resolution < 8:
        raise ValueError(f"resolution={resolution} is too coarse to mesh a metaball (need >= 8)")
    active = k > 0
    if not np.any(active):
        raise ValueError("metaball solid is empty: no control point has k > 0")
    kk, cc = k[active], centers[active]
    reach = float(np.sqrt(kk.sum()))
    lo, hi = cc.min(axis=0) - reach, cc.max(axis=0) + reach
    h = float((hi - lo).max()) / coarse
    shape = tuple(int(np.ceil((hi[i] - lo[i]) / h)) + 1 for i in range(3))
    vals = radius_field_on_grid(kk, cc, lo, h, shape)
    box = occupied_box(vals, lo, h)
    if box is None:
        # the solid can be smaller than one coarse cell: fall back to the control points' extent
        box = occupied_box(vals, lo, h, level=np.min(vals) * 1.0001)
    lo2, hi2 = box
    h2 = float((hi2 - lo2).max()) / resolution
    pad = 2
    n = resolution + 1 + 2 * pad
    # a cube grid of fixed size keeps one compiled kernel per resolution
    center = 0.5 * (lo2 + hi2)
    origin = center - h2 * (n - 1) / 2.0
    vals = radius_field_on_grid(kk, cc, origin, h2, (n, n, n))
    if not np.any(vals <= 1.0):
        raise ValueError(
            f"metaball solid is empty or thinner than the grid spacing {h2:.3g} at resolution {resolution}"
        )
    return vals, origin, h2


def occupied_box(values, origin, spacing, level: float = 1.0):
    """Corners (low, high) of the grid's nodes with values <= `level`, one cell added on every
    side: the box that holds the solid, for a finer grid; None when no node is inside."""
    inside = np.argwhere(values <= level)
    if len(inside) == 0:
        return None
    return origin + (inside.min(axis=0) - 1) * spacing, origin + (inside.max(axis=0) + 1) * spacing
