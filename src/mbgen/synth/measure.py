"""Grain shape measures with the Sand Atlas definitions, for calibrating synthetic populations.

The Sand Atlas tables (../shared/data/sand-atlas, e.g. ottawa-0000009.csv) are computed by the
sand-atlas package on labelled XRCT voxels with spam.label, and we repeat those definitions on a
voxel mask at the scan's voxel size (7.3 µm for ottawa-0000009) so that the numbers compare:

- volume V = voxel count × voxel volume; equivalent diameter d = (6V/π)^(1/3);
- major ≥ middle ≥ minor axis lengths L ≥ I ≥ S: the principal axes of the inertia ellipsoid
  (square roots of the voxel-coordinate covariance eigenvalues) scaled so that L·I·S = d³ (the
  table satisfies this to machine precision);
- flatness S/I and elongation I/L;
- true (Wadell) sphericity π^(1/3) (6V)^(2/3) / A, with V from the voxel count and A the area of
  the marching-cubes surface (level 0.5) of the mask smoothed by a Gaussian of σ = 0.75 voxel;
- convexity V / V_hull, V_hull = the voxels whose centres lie in the convex hull of the grain's
  voxel centres.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import ConvexHull
from skimage import measure

from mbgen.synth.voxels import grain_mask, voxelize

__all__ = ["SAND_ATLAS_COLUMNS", "mask_measures", "mesh_measures"]

# our key -> the Sand Atlas CSV column
SAND_ATLAS_COLUMNS = {
    "equivalent_diameter": "Equivalent Diameter (µm)",
    "sphericity": "True Sphericity (-)",
    "flatness": "Flatness (-)",
    "elongation": "Elongation (-)",
    "convexity": "Convexity (-)",
}


def mask_measures(mask: np.ndarray, voxel_size: float, *, smoothing: float = 0.75) -> dict[str, float]:
    """Sand Atlas shape measures of one grain's voxel mask.

    Parameters
    ----------
    mask : ndarray of bool, shape (n0, n1, n2)
        The grain's voxels (one connected body).
    voxel_size : float
        Voxel edge length; lengths come out in its unit.
    smoothing : float
        Gaussian σ in voxels applied before meshing for the surface area (Sand Atlas: 0.75).

    Returns
    -------
    dict with keys volume, equivalent_diameter, major, middle, minor, flatness, elongation,
    sphericity, convexity.
    """
    mask = np.asarray(mask, dtype=bool)
    n = int(mask.sum())
    if n < 8:
        raise ValueError(f"grain mask has {n} voxels; too few to measure a shape")
    h = float(voxel_size)
    volume = n * h**3
    d_eq = np.cbrt(6.0 * volume / np.pi)
    idx = np.argwhere(mask).astype(float)
    eig = np.sort(np.linalg.eigvalsh(np.cov(idx.T, bias=True)))[::-1]
    axes = np.sqrt(np.maximum(eig, 0.0))
    axes *= d_eq / np.cbrt(axes.prod())
    padded = np.pad(mask.astype(np.float32), 2)
    smooth = ndimage.gaussian_filter(padded, sigma=smoothing)
    verts, faces, _, _ = measure.marching_cubes(smooth, level=0.5, spacing=(h, h, h))
    area = measure.mesh_surface_area(verts, faces)
    hull = ConvexHull(idx)
    hull_mesh = trimesh.Trimesh(idx[hull.vertices], _remap(hull.simplices, hull.vertices), process=False)
    inside = voxelize(hull_mesh, 1.0, (0.0, 0.0, 0.0), mask.shape) | mask
    return {
        "volume": volume,
        "equivalent_diameter": d_eq,
        "major": axes[0],
        "middle": axes[1],
        "minor": axes[2],
        "flatness": axes[2] / axes[1],
        "elongation": axes[1] / axes[0],
        "sphericity": np.pi ** (1 / 3) * (6.0 * volume) ** (2 / 3) / area,
        "convexity": n / int(inside.sum()),
    }


def _remap(simplices, vertices):
    lookup = np.empty(int(vertices.max()) + 1, dtype=np.int64)
    lookup[vertices] = np.arange(len(vertices))
    return lookup[simplices]


def mesh_measures(mesh: trimesh.Trimesh, voxel_size: float, **kwargs) -> dict[str, float]:
    """`mask_measures` of a closed mesh voxelised at `voxel_size` (as a scan would see it)."""
    mask, _ = grain_mask(mesh, voxel_size, pad=1)
    return mask_measures(mask, voxel_size, **kwargs)


def compare_to_table(measured, table, *, mean_tol: float = 0.03, std_tol: float = 0.25):
    """Per-feature means and standard deviations, ours vs a Sand Atlas table, with pass flags.

    Parameters
    ----------
    measured : sequence of dict or pandas.DataFrame
        Rows from `mask_measures` / `mesh_measures`.
    table : str, path or pandas.DataFrame
        A Sand Atlas CSV (columns as in `SAND_ATLAS_COLUMNS`).
    mean_tol, std_tol : float
        Allowed relative error of the mean and of the standard deviation.

    Returns
    -------
    pandas.DataFrame indexed by feature with columns atlas_mean, mean, mean_err, atlas_std, std,
    std_err, ok (relative errors are signed: ours / atlas - 1).
    """
    import pandas as pd

    ours = pd.DataFrame(list(measured)) if not isinstance(measured, pd.DataFrame) else measured
    atlas = pd.read_csv(table) if not isinstance(table, pd.DataFrame) else table
    rows = {}
    for key, col in SAND_ATLAS_COLUMNS.items():
        am, asd = float(atlas[col].mean()), float(atlas[col].std())
        m, sd = float(ours[key].mean()), float(ours[key].std())
        rows[key] = {
            "atlas_mean": am, "mean": m, "mean_err": m / am - 1.0,
            "atlas_std": asd, "std": sd, "std_err": sd / asd - 1.0,
        }
        rows[key]["ok"] = abs(rows[key]["mean_err"]) <= mean_tol and abs(rows[key]["std_err"]) <= std_tol
    return pd.DataFrame.from_dict(rows, orient="index")
