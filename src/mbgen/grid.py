"""The metaball field f^(-1/2) on regular grids, in plain NumPy and numba, without JAX.

Meshing (`mbgen.metaball.mesh_metaball`), the shape features' meshes (`mbgen.features`), generation's
validity check and the exports all read a solid from these grids. The module imports neither JAX
nor trimesh, so the feature workers that `mbgen.shape_features_many` spawns start in well under a
second instead of paying JAX's ~3 s import each (issue #17).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["metaball_grid", "occupied_box", "radius_field_on_grid"]


def radius_field_on_grid(k, centers, origin, spacing, shape, *, exact: bool = True) -> np.ndarray:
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
    exact : bool
        False: the nodes away from the level f = 1 hold bounds of f^(-1/2) on their side of 1
        (`_bounded_field`), for callers that need the solid's nodes or its marching-cubes mesh only.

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
    shape = tuple(int(s) for s in shape)
    return _field_on_axes(k, centers, [origin[i] + spacing * np.arange(shape[i]) for i in range(3)], far=not exact)


def _field_on_axes(k, centers, axes, far: bool = False) -> np.ndarray:
    """`radius_field_on_grid` on the grid of three 1-D node coordinate arrays; with `far`, the
    nodes far from the surface get bounds of their values instead (`_bounded_field`)."""
    dtype = np.float32  # the f^(-1/2) level set needs no more precision than the grid spacing
    k = np.asarray(k, dtype=np.float64)
    centers = np.asarray(centers, dtype=np.float64)
    axes = [np.asarray(a, dtype=np.float64) for a in axes]
    # squared offsets per axis and control point, shape (n, side); float64 before the cast keeps
    # far-off grids (large translations) from losing digits to cancellation
    d2 = [np.ascontiguousarray(((axes[i][None, :] - centers[:, i : i + 1]) ** 2).astype(dtype)) for i in range(3)]
    if far:
        return _bounded_field(k.astype(dtype), *d2, k, centers, *axes, _BLOCK, _MARGIN)
    return _separable_field(k.astype(dtype), *d2)


_BLOCK = 4  # nodes a side of `_bounded_field`'s blocks (smaller: tighter bounds, more of them)
# how far the bounds of f must clear the level (f = 1) for a block to count as decided: well above
# the float32 sum's relative rounding (~40 terms x 6e-8), so every decided node has the sign its
# computed value would have
_MARGIN = 1e-4


# The nodes far from the surface (issue #17, 2026-12-18): marching cubes reads a node's value only
# on a grid edge or cell that the level crosses; elsewhere only its side of the level matters. So
# the grid is cut into blocks of _BLOCK³ nodes, and for each block and control point the nearest
# and farthest distance to the block widened by one node on every side bounds k / r², hence f,
# over the widened block. A block whose bounds put the whole widened block on one side (f > 1 +
# margin or f < 1 - margin) holds no node of a crossed edge or cell (each node's neighbours,
# diagonal ones included, lie in the widened block), so its nodes get the bound on their side
# (f_lo^(-1/2) < 1 inside, f_hi^(-1/2) > 1 outside) instead of the sum; the mesh is unchanged.
@numba.njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "afn"}, error_model="numpy")
def _bounded_field(k, dx2, dy2, dz2, k64, centers, ax, ay, az, block, margin):
    """`_separable_field` at the nodes near the level f = 1, bounds elsewhere (see above)."""
    m, nx = dx2.shape
    ny, nz = dy2.shape[1], dz2.shape[1]
    bx, by, bz = (nx + block - 1) // block, (ny + block - 1) // block, (nz + block - 1) // block
    # the squared nearest and farthest offsets per axis, control point and block: r² splits by axis
    near = [np.empty((m, count)) for count in (bx, by, bz)]
    far = [np.empty((m, count)) for count in (bx, by, bz)]
    for a, (nodes, count) in enumerate(((ax, bx), (ay, by), (az, bz))):
        for p in range(m):
            c = centers[p, a]
            for q in range(count):
                lo, hi = nodes[max(q * block - 1, 0)], nodes[min((q + 1) * block, nodes.shape[0] - 1)]
                near[a][p, q] = max(0.0, lo - c, c - hi) ** 2
                far[a][p, q] = max(abs(c - lo), abs(c - hi)) ** 2
    fill = np.zeros((bx, by, bz), np.float32)  # 0: sum the block's nodes; else their value's bound
    f_lo = np.empty(bz)
    f_hi = np.empty(bz)
    for qi in range(bx):
        for qj in range(by):
            f_lo[:] = 0
            f_hi[:] = 0
            for p in range(m):
                n_xy, f_xy, kp = near[0][p, qi] + near[1][p, qj], far[0][p, qi] + far[1][p, qj], k64[p]
                if kp >= 0:
                    for ql in range(bz):
                        f_lo[ql] += kp / (f_xy + far[2][p, ql])
                        # a control point inside the block: no upper bound (inf, never "outside")
                        f_hi[ql] += kp / (n_xy + near[2][p, ql])
                else:  # a negative weight lowers f most where it is nearest (-inf: never "inside")
                    for ql in range(bz):
                        f_lo[ql] += kp / (n_xy + near[2][p, ql])
                        f_hi[ql] += kp / (f_xy + far[2][p, ql])
            for ql in range(bz):
                if f_lo[ql] > 1.0 + margin:
                    fill[qi, qj, ql] = 1.0 / math.sqrt(f_lo[ql])
                elif f_hi[ql] < 1.0 - margin:
                    fill[qi, qj, ql] = 1.0 / math.sqrt(f_hi[ql])
    tiny = np.float32(np.finfo(np.float32).tiny)
    out = np.empty((nx, ny, nz), np.float32)
    acc = np.empty(nz, np.float32)
    for i in range(nx):
        for j in range(ny):
            qi, qj = i // block, j // block
            # one run per row, from its first block to sum to its last: long runs keep the loop
            # vectorised (runs of single blocks cost more than they saved)
            lo, hi = bz, -1
            for ql in range(bz):
                if fill[qi, qj, ql] == 0:
                    lo, hi = min(lo, ql), ql
            for ql in range(bz):
                if ql < lo or ql > hi:
                    for l in range(ql * block, min((ql + 1) * block, nz)):
                        out[i, j, l] = fill[qi, qj, ql]
            if hi < 0:
                continue
            l0, l1 = lo * block, min((hi + 1) * block, nz)
            width = l1 - l0
            acc[:width] = 0
            for p in range(m):
                b = dx2[p, i] + dy2[p, j]
                kp = k[p]
                # a view from 0, not a loop from l0: with a variable start LLVM left it scalar (3x slower)
                row = dz2[p, l0:l1]
                for q in range(width):
                    acc[q] += kp / max(b + row[q], tiny)
            for q in range(width):
                out[i, j, l0 + q] = np.float32(1.0) / np.sqrt(acc[q])
    return out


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


def metaball_grid(k, centers, *, resolution: int = 64, coarse: int = 24, exact: bool = True):
    """The grid `mbgen.metaball.mesh_metaball` meshes: (values of f^(-1/2), origin (3,), spacing),
    found in the two passes described there.

    The grid's nodes are those of a cube of N = resolution + 5 nodes a side centred on the solid's
    box (resolution cells across its longest side, 2 more on each end), cropped on the shorter
    sides to the box and the same 2 cells: the longest side is the cube's whole side. With
    ``exact=False`` the nodes away from the surface hold bounds of f^(-1/2) on their side of 1,
    not its value (`_bounded_field`): the same marching-cubes mesh for less work.
    """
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
    center = 0.5 * (lo2 + hi2)
    origin = center - h2 * (n - 1) / 2.0
    axes = [origin[i] + h2 * np.arange(n) for i in range(3)]
    # Only the cube's nodes within `pad` cells of the box on every side: the nodes beyond are
    # outside the solid (the same assumption the cube already makes along the longest side), so
    # the crop changes no node's value and no mesh, and it skips ~40 % of a bench avatar's nodes
    # (issue #17). The kept nodes keep their coordinates (slices of the cube's axes). Should the
    # solid reach a cropped face anyway, the whole cube is evaluated, as before.
    first = [max(0, int(np.floor((lo2[i] - origin[i]) / h2)) - pad) for i in range(3)]
    last = [min(n - 1, int(np.ceil((hi2[i] - origin[i]) / h2)) + pad) for i in range(3)]
    vals = _field_on_axes(kk, cc, [axes[i][first[i] : last[i] + 1] for i in range(3)], far=not exact)
    cut = [(first[i] > 0, last[i] < n - 1) for i in range(3)]
    faces = [np.take(vals, [0, -1][side], axis=i) for i in range(3) for side in range(2) if cut[i][side]]
    if any(np.any(face <= 1.0) for face in faces):
        first, vals = [0, 0, 0], _field_on_axes(kk, cc, axes, far=not exact)
    origin = np.array([axes[i][first[i]] for i in range(3)])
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


def cells_reaching(k, centers, axes, level: float, widen: float = 0.0) -> np.ndarray:
    """Which cells of the grid on `axes` may hold a point with f ≥ `level`: an upper bound of f over
    each closed cell (widened by `widen` on every side), Σ_i k_i / d_i², d_i the distance from
    control point i to the cell, reaches `level`. Cells that do not hold f < `level` everywhere.

    k (n,) with k ≥ 0, centers (n, 3), axes three 1-D node coordinate arrays (X,), (Y,), (Z,)
    → bool (X - 1, Y - 1, Z - 1). A cell holding a control point with k > 0 always reaches.
    """
    k = np.asarray(k, np.float64)
    centers = np.asarray(centers, np.float64)
    if np.any(k < 0):
        raise ValueError("cells_reaching: the bound needs k >= 0")
    # squared distance from each control point to each cell's span, per axis: r² splits by axis
    near = []
    for a in range(3):
        lo = np.asarray(axes[a], np.float64)[:-1, None] - widen
        hi = np.asarray(axes[a], np.float64)[1:, None] + widen
        c = centers[None, :, a]
        near.append(np.ascontiguousarray((np.maximum(0.0, np.maximum(lo - c, c - hi)) ** 2).T))  # (n, cells)
    return _cells_reaching(k, near[0], near[1], near[2], float(level))


# Written out in numba like `_bounded_field`: blocks of cells first (the distance to a block is the
# least of its cells' per axis), so the cells far from every piece cost one sum per block; a cell
# stops summing as soon as its bound reaches the level. NumPy would build every (n, X, Y, Z) term.
@numba.njit(cache=True, nogil=True)
def _bound_reaches(k, nx, ny, nz, i, j, l, level):
    s = 0.0
    for p in range(k.shape[0]):
        if k[p] <= 0.0:
            continue
        d2 = nx[p, i] + ny[p, j] + nz[p, l]
        if d2 <= 0.0:
            return True
        s += k[p] / d2
        if s >= level:
            return True
    return False


@numba.njit(cache=True, nogil=True)
def _block_near(near, block):
    m, cells = near.shape
    count = (cells + block - 1) // block
    out = np.empty((m, count))
    for p in range(m):
        for q in range(count):
            out[p, q] = near[p, q * block : min((q + 1) * block, cells)].min()
    return out


@numba.njit(cache=True, nogil=True)
def _cells_reaching(k, nx, ny, nz, level, block=4):
    cx, cy, cz = nx.shape[1], ny.shape[1], nz.shape[1]
    bx, by, bz = _block_near(nx, block), _block_near(ny, block), _block_near(nz, block)
    out = np.zeros((cx, cy, cz), np.bool_)
    for qi in range(bx.shape[1]):
        for qj in range(by.shape[1]):
            for ql in range(bz.shape[1]):
                if not _bound_reaches(k, bx, by, bz, qi, qj, ql, level):
                    continue
                for i in range(qi * block, min((qi + 1) * block, cx)):
                    for j in range(qj * block, min((qj + 1) * block, cy)):
                        for l in range(ql * block, min((ql + 1) * block, cz)):
                            out[i, j, l] = _bound_reaches(k, nx, ny, nz, i, j, l, level)
    return out


@numba.njit(cache=True, nogil=True)
def cells_apart(reach, cells) -> bool:
    """Whether the cells at `cells` (m, 3) of the bool grid `reach` lie in more than one 26-connected
    group of its True cells (False when the first is not True): a flood fill from the first that
    stops once it has met all the others. Written out because only the group of one cell is
    needed: `scipy.ndimage.label` labels the whole grid (~0.5 ms a 27³ grid, ten times this)."""
    cx, cy, cz = reach.shape
    if cells.shape[0] == 0 or not reach[cells[0, 0], cells[0, 1], cells[0, 2]]:
        return False
    seen = np.zeros((cx, cy, cz), np.bool_)
    want = np.zeros((cx, cy, cz), np.bool_)
    left = 0
    for p in range(cells.shape[0]):
        i, j, l = cells[p, 0], cells[p, 1], cells[p, 2]
        if not want[i, j, l]:
            want[i, j, l] = True
            left += 1
    stack = np.empty((cx * cy * cz, 3), np.int64)
    stack[0] = cells[0]
    seen[cells[0, 0], cells[0, 1], cells[0, 2]] = True
    top = 1
    while top > 0:
        top -= 1
        i, j, l = stack[top, 0], stack[top, 1], stack[top, 2]
        if want[i, j, l]:
            left -= 1
            if left == 0:
                return False
        for di in range(-1, 2):
            for dj in range(-1, 2):
                for dl in range(-1, 2):
                    a, b, c = i + di, j + dj, l + dl
                    if 0 <= a < cx and 0 <= b < cy and 0 <= c < cz and reach[a, b, c] and not seen[a, b, c]:
                        seen[a, b, c] = True
                        stack[top, 0], stack[top, 1], stack[top, 2] = a, b, c
                        top += 1
    return True
