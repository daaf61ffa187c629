"""A closed surface reconstructed from a grain's scanned points, for grains with no true solid.

The fit report of a point-cloud grain has no solid to compare the avatar's area and sphericity
with (issue #18 item 4). This module makes one: screened Poisson reconstruction (Kazhdan & Hoppe
2013) of the cloud by MeshLab's implementation through `pymeshlab`, an optional dependency
(``pip install mbgen[recon]``: GPL-3.0, ~280 MB, and it loads the system's libGL.so.1, Debian's
libgl1). Without it `reconstruct_cloud` raises `ReconstructionUnavailable` and the report's
recon_* columns are NaN.

Why this library: the previous prototype (a hand-written Hoppe signed distance) failed on stone 9,
whose scan is open at the bottom; screened Poisson closes such holes with a smooth cap. open3d-cpu
did not import here (libusb missing), meshlib is not free for commercial use, and
point-cloud-utils has no surface reconstruction (its fast winding number marched at 0.5 gave
sphericity errors of −9 to −14 % on the stones). Measured on the 8 stones with meshes
(experiments/fit_features/recon_check.py): see that README for how close the reconstruction's
sphericity and area come to the meshes'.
"""

from __future__ import annotations

import numpy as np
import trimesh

__all__ = ["ReconstructionUnavailable", "reconstruct_cloud", "radial_normals", "unsupported_share"]


class ReconstructionUnavailable(RuntimeError):
    """pymeshlab is not installed or does not load (e.g. libGL.so.1 missing)."""


def radial_normals(points: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    """Unit normals at `points`, each turned to point away from the cloud's centroid.

    Scanners export normals whose sign flips from point to point (eesd stone 3: 10 % of its
    normals point into the stone), and screened Poisson builds bumps wherever they do. Turning
    each one outward from the centroid is right for a grain that is star-shaped about its centroid,
    which stones and sand grains are. Without normals they are estimated from the 12 nearest
    neighbours (`mbgen.serialize.init.estimate_normals`).
    """
    p = np.asarray(points, dtype=np.float64)
    if normals is None:
        from mbgen.serialize.init import estimate_normals

        n = np.asarray(estimate_normals(p), dtype=np.float64)
    else:
        n = np.asarray(normals, dtype=np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    s = np.sign(np.sum((p - p.mean(axis=0)) * n, axis=1))
    s[s == 0] = 1.0
    return n * s[:, None]


def reconstruct_cloud(points, normals=None, *, depth: int = 8, box: float = 1.5, name: str = "points") -> trimesh.Trimesh:
    """The closed, outward-wound surface of a scanned grain by screened Poisson reconstruction.

    Parameters
    ----------
    points : ndarray of shape (m, 3)
        The grain's scanned surface points (any unit; best the whole cloud, not a subsample: from
        the serializer's 2,000-point hull the 8 meshed stones came out +2.7 to +5.5 % more spherical).
    normals : ndarray of shape (m, 3) or None
        Their normals, of either sign (see `radial_normals`); estimated when None.
    depth : int
        Octree depth of the reconstruction (MeshLab's default 8: cells of 1/256 of the box).
    box : float
        The reconstruction's box over the cloud's (MeshLab's `scale`, default 1.1). At 1.1 a cube
        scanned without a disc of 2 % of its area on one face gave no closed surface (the surface
        ran out of the hole into the box's wall); at 1.5 it closed within 0.1 % of the volume.
    name : str
        The grain, for error messages.

    Returns
    -------
    trimesh.Trimesh
        The largest closed component (scan noise inside a stone gives small inner shells).

    Raises
    ------
    ReconstructionUnavailable
        When pymeshlab cannot be imported.
    ValueError
        For fewer than 10 points, or when the reconstruction has no closed component.
    """
    try:
        import pymeshlab
    except (ImportError, OSError) as e:  # OSError: a shared library it loads is missing
        raise ReconstructionUnavailable(f"cloud reconstruction needs pymeshlab (pip install 'mbgen[recon]'): {e}") from e
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 10:
        raise ValueError(f"{name}: reconstruction needs at least 10 points of shape (m, 3), got {p.shape}")
    if int(depth) < 1 or not float(box) >= 1.0:
        raise ValueError(f"{name}: reconstruction needs depth >= 1 and box >= 1, got depth={depth}, box={box}")
    n = radial_normals(p, normals)
    # centre and scale to O(1): MeshLab's octree and cleaning tolerances are absolute
    c, s = p.mean(axis=0), float(np.ptp(p, axis=0).max()) or 1.0
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=(p - c) / s, v_normals_matrix=n))
    # one thread: with MeshLab's default (2 here) the stones took 25-57 s each on the shared 2-core
    # machine instead of 3-11 s
    ms.generate_surface_reconstruction_screened_poisson(depth=int(depth), preclean=True, threads=1,
                                                   scale=float(box))
    m = ms.current_mesh()
    mesh = trimesh.Trimesh(m.vertex_matrix() * s + c, m.face_matrix(), process=True)
    parts = [q for q in mesh.split(only_watertight=True)]
    if not parts:
        # seen on a cube with one whole face unscanned: the surface runs out of the hole to the
        # reconstruction's box, so there is no solid to measure
        raise ValueError(f"{name}: screened Poisson reconstruction gave no closed surface (the cloud has a hole "
                         "too large to bridge)")
    out = max(parts, key=lambda q: abs(float(q.volume)))
    if out.volume < 0:
        out.invert()
    return out


def unsupported_share(mesh: trimesh.Trimesh, points, *, spacings: float = 5.0) -> float:
    """Share of `mesh`'s area farther than `spacings` times the cloud's median point spacing from
    every scanned point: the part of a reconstruction that bridges a hole of the scan, a guess of
    the library rather than a measurement (0 for a fully scanned grain)."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    tree = cKDTree(p)
    spacing = float(np.median(tree.query(p, k=2)[0][:, 1]))
    d, _ = tree.query(mesh.triangles_center)
    a = mesh.area_faces
    return float(a[d > spacings * spacing].sum() / a.sum())
