"""Export avatars to the files DEM codes and viewers read.

`export_avatars(avatars, folder, format=...)` writes one folder per (avatar set, format), through a
temporary folder that is renamed into place only when every file is written, so a failed export
leaves nothing that looks complete. Every length is physical: the avatar's centred coordinates
times its `scale` (and, with ``frame="scan"``, plus its `translation`, i.e. back where the grain sat
in the scan, `AvatarSet.in_scan_frame`). Each folder holds ``export.json``: what was written, with
the per-avatar volumes and, for clumps, the volume errors.

Formats
-------
``stl``, ``obj``
    One closed triangle mesh of the f = 1 surface per avatar (``<name>.stl`` binary STL,
    ``<name>.obj``), marching cubes at ``resolution`` cells along the grain's longest side
    (`mbgen.metaball.mesh_metaball`). A mesh that is not watertight is refused, not written.
``vtk``, ``vtu``
    The same meshes for ParaView: legacy binary ``<name>.vtk`` or XML ``<name>.vtu`` (zlib), written
    with meshio; cell data ``particle`` holds the avatar's index in the set.
``metaball``
    The particles for a metaball DEM code, in the layout of the ComFluSoM code's metaball particles
    (its ``MetaP0``/``MetaK`` arrays: control points in the body frame and their weights, with the
    particle's centre ``X`` and orientation quaternion ``Q``). Two files with the same content:

    ``metaballs.txt``, plain text, ``#`` starts a comment; then ``units U`` and ``particles N``, then
    per particle::

        particle NAME
        n n_i                       # active control points (k > 0); switched-off ones are dropped
        centre cx cy cz             # centre of mass of the solid, frame coordinates
        quaternion qw qx qy qz      # unit quaternion, body frame -> frame: x = centre + R(q) p
        volume V                    # of the solid f >= 1 (length^3), from its mesh
        inertia I1 I2 I3            # principal moments per unit density (length^5), ascending
        metaP                       # n_i lines: x y z of each control point in the body frame
        metaK                       # n_i lines: k of each control point (length^2)
        end

    The body frame has its origin at the centre of mass and its axes along the principal axes of
    inertia (ascending moments; right-handed), as DEM codes integrate rotations in that frame. The
    field is f(x) = Σ_i k_i / |x − (centre + R p_i)|² and the solid is f ≥ 1 (paper Eq. 7).

    ``metaballs.npz``: ``names`` (N,), ``centre`` (N, 3), ``quaternion`` (N, 4) as (w, x, y, z),
    ``volume`` (N,), ``inertia`` (N, 3), and the control points of all particles concatenated,
    ``metaP`` (T, 3) and ``metaK`` (T,), particle i owning rows ``offsets[i]:offsets[i+1]``;
    ``units`` and ``format_version`` as 0-d strings. `read_metaball_file` reads either back.
``sdf``
    A level-set grid per avatar for level-set DEM, ``<name>.npz`` with ``phi`` (nx, ny, nz), the
    grid ``origin`` (3,) (the node phi[0, 0, 0]) and ``spacing`` (scalar), ``units``. Node (i, j, l)
    sits at origin + spacing · (i, j, l). Convention: phi is the Euclidean signed distance to the
    surface, negative inside, zero on the surface, in length units (|∇phi| = 1), which is what
    LS-DEM codes interpolate for penetration depth and normals. Why not a function of the field
    itself: f^(-1/2) − 1 is a distance only for a single control point (there it equals
    (r − √k)/√k); for a general metaball its slope varies over the surface, so penetrations read
    from it would depend on where two grains touch. The sign comes from the field (f ≥ 1 is
    inside, exactly); the magnitude is the exact point-to-triangle distance to the f = 1 mesh at
    ``resolution``, with candidate triangles taken from the nearest mesh vertices (a KD-tree), which
    is what makes it fast enough for thousands of grains (trimesh's general closest-point query
    took 13 s for 20,000 nodes on a 24 k-face mesh on the development machine; this takes 1-4 s for
    166,000); nodes far from the surface take the closest point of the nearest near-surface node.
    The grid spans the solid's bounding box
    plus ``sdf_padding`` nodes, with ``sdf_cells`` cells along its longest side.
``clump``
    A multi-sphere clump per avatar for codes that only take spheres: ``<name>.txt`` (``#`` comment
    header, then one ``x y z r`` line per sphere, frame coordinates) and ``clumps.csv`` (name,
    spheres, volume, clump volume, relative volume error). Spheres are inscribed: on a grid with
    ``clump_cells`` cells along the longest side, each sphere is centred on the uncovered inside
    node farthest from the surface, with that distance as radius (the signed-distance grid above);
    spheres are added until the clump's volume is within ``clump_max_error`` of the solid's
    (both measured by counting the grid's nodes), or refused if that takes more than
    ``clump_max_spheres``. The error is negative (inscribed spheres never fill the solid) and is
    reported per avatar.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from mbgen.metaball import AvatarSet, Metaball, radius_field_on_grid

__all__ = [
    "FORMATS",
    "MIN_RESOLUTION",
    "avatar_metaball",
    "clump_spheres",
    "export_avatars",
    "inertia_frame",
    "read_metaball_file",
    "signed_distance_grid",
    "surface_mesh",
]

FORMATS = ("stl", "obj", "vtk", "vtu", "metaball", "sdf", "clump")
FRAMES = ("centred", "scan")
# mesh_metaball's own floor: below 8 cells the marching-cubes box cannot hold a closed surface
MIN_RESOLUTION = 8
METABALL_FILE_VERSION = 1


# --- geometry -------------------------------------------------------------------------------


def avatar_metaball(avatars: AvatarSet, i: int, *, frame: str = "centred") -> Metaball:
    """Avatar i in physical units: scaled, and with ``frame="scan"`` also moved back into the scan.

    Parameters
    ----------
    avatars : AvatarSet
    i : int
    frame : {"centred", "scan"}
        "centred" keeps each grain about its own centroid; "scan" applies `translation` too.

    Returns
    -------
    Metaball
        k in length² and centers in length (the set's `units`).
    """
    if frame == "scan":
        return avatars.in_scan_frame(i)
    if frame != "centred":
        raise ValueError(f"frame='{frame}' is not one of {FRAMES}")
    s = float(avatars.scale[i])
    return Metaball(k=avatars.k[i] * s * s, centers=avatars.centers[i] * s)


def surface_mesh(metaball: Metaball, *, resolution: int, name: str = "avatar") -> trimesh.Trimesh:
    """Closed mesh of the f = 1 surface, refused (ValueError naming `name`) unless watertight.

    Parameters
    ----------
    metaball : Metaball
    resolution : int
        Marching-cubes cells along the solid's longest side (>= `MIN_RESOLUTION`).
    name : str
        Used in error messages.
    """
    _check_resolution(resolution, "resolution")
    try:
        mesh = metaball.mesh(resolution)
    except ValueError as exc:
        raise ValueError(f"avatar '{name}': cannot mesh at resolution={resolution}: {exc}") from exc
    if len(mesh.faces) == 0 or not mesh.is_watertight or mesh.volume <= 0:
        raise ValueError(
            f"avatar '{name}': the mesh at resolution={resolution} is not a closed surface "
            f"({len(mesh.faces)} faces, watertight={mesh.is_watertight}); the resolution is too "
            "coarse for this grain: raise it"
        )
    return mesh


def inertia_frame(mesh: trimesh.Trimesh):
    """Centre of mass, body-to-frame rotation and principal moments of a closed mesh (unit density).

    Returns
    -------
    centre : ndarray of shape (3,)
    rotation : ndarray of shape (3, 3)
        Columns are the principal axes (right-handed), ascending moments: x = centre + rotation @ p.
    moments : ndarray of shape (3,)
        Principal moments of inertia per unit density (length^5), ascending.
    """
    centre = np.asarray(mesh.center_mass, dtype=float)
    inertia = np.asarray(mesh.moment_inertia, dtype=float)  # about the centre of mass
    moments, axes = np.linalg.eigh(0.5 * (inertia + inertia.T))
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1.0
    return centre, axes, moments


def _grid_distance(mesh: trimesh.Trimesh, nodes: np.ndarray, shape, *, band: float = 2.0, nearest: int = 2, polish: int = 2, chunk: int = 8192) -> np.ndarray:
    """Unsigned distance from each grid node to the mesh surface, shape (m,).

    Nodes within `band` longest-edge lengths of a vertex get the exact closest point over the
    triangles touching their `nearest` closest vertices (the closest surface point lies on one of
    them unless the mesh is coarse against the distance). Every other node takes the closest point
    of its nearest band node (scipy's Euclidean distance transform gives that node), a true surface
    point, so its distance is an upper bound, then `polish` sweeps let each node take a neighbour's
    closest point where that is nearer. A KD-tree query
    from deep inside would visit every vertex (all are about equally far), which is why the far
    nodes are not queried directly.
    """
    from scipy import ndimage

    faces = np.asarray(mesh.faces)
    vertices = np.asarray(mesh.vertices)
    triangles = vertices[faces]
    edge = float(mesh.edges_unique_length.max())
    tree = cKDTree(vertices)
    dist0, _ = tree.query(nodes, distance_upper_bound=band * edge)
    near = np.flatnonzero(np.isfinite(dist0))
    if len(near) == 0:
        raise ValueError("no grid node lies near the surface mesh; the grid is too coarse for it")
    # vertex -> incident faces as CSR, so each node is paired only with real faces
    flat = faces.ravel()
    order = np.argsort(flat, kind="stable")
    incident = order // 3
    start = np.searchsorted(flat[order], np.arange(len(vertices) + 1))
    closest = np.empty((len(near), 3))
    for s in range(0, len(near), chunk):
        rows = near[s : s + chunk]
        _, vidx = tree.query(nodes[rows], k=nearest)
        vidx = vidx.reshape(-1)
        owner = np.repeat(np.arange(len(rows)), nearest)
        counts = start[vidx + 1] - start[vidx]
        pair_owner = np.repeat(owner, counts)
        within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        pair_face = incident[np.repeat(start[vidx], counts) + within]
        q = trimesh.triangles.closest_point(triangles[pair_face], nodes[rows][pair_owner])
        d2 = np.sum((q - nodes[rows][pair_owner]) ** 2, axis=1)
        # per node, the pair with the smallest distance: sort by (owner, d2) and take each first
        pick = np.lexsort((d2, pair_owner))
        first = pick[np.r_[True, pair_owner[pick][1:] != pair_owner[pick][:-1]]]
        closest[s : s + len(rows)] = q[first]
    near_mask = np.zeros(len(nodes), dtype=bool)
    near_mask[near] = True
    slot = np.full(len(nodes), -1)
    slot[near] = np.arange(len(near))
    idx = ndimage.distance_transform_edt(~near_mask.reshape(shape), return_distances=False, return_indices=True)
    nearest_band = np.ravel_multi_index(tuple(idx.reshape(3, -1)), shape)
    q = closest[slot[nearest_band]].reshape(*shape, 3)
    x = nodes.reshape(*shape, 3)
    d = np.linalg.norm(x - q, axis=-1)
    # the nearest band node's closest point is not always the best one (the band's edge is
    # jagged): let each node try its neighbours' closest points too. Any surface point gives an
    # upper bound, so taking the minimum only ever helps (np.roll's wrap-around included).
    offsets = [(i, j, l) for i in (-1, 0, 1) for j in (-1, 0, 1) for l in (-1, 0, 1) if (i, j, l) != (0, 0, 0)]
    for _ in range(polish):
        for off in offsets:
            qn = np.roll(q, off, axis=(0, 1, 2))
            dn = np.linalg.norm(x - qn, axis=-1)
            better = dn < d
            d = np.where(better, dn, d)
            q = np.where(better[..., None], qn, q)
    return d.reshape(-1)


def _grid_nodes(origin, spacing: float, shape) -> np.ndarray:
    """Positions of a regular grid's nodes, shape (prod(shape), 3), in C order of the node indices."""
    axes = [origin[i] + spacing * np.arange(shape[i]) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def signed_distance_grid(
    metaball: Metaball,
    *,
    cells: int = 48,
    padding: int = 3,
    resolution: int = 64,
    mesh: trimesh.Trimesh | None = None,
    name: str = "avatar",
):
    """Euclidean signed distance to the f = 1 surface on a regular grid, negative inside.

    Parameters
    ----------
    metaball : Metaball
    cells : int
        Grid cells along the longest side of the solid's bounding box.
    padding : int
        Extra nodes beyond the box on every side (so a contact just outside is still on the grid).
    resolution : int
        Resolution of the surface mesh the distances are measured to.
    mesh : trimesh.Trimesh, optional
        That mesh, when the caller already has it.
    name : str
        Used in error messages.

    Returns
    -------
    phi : ndarray of shape (nx, ny, nz)
        Signed distance (length units): < 0 inside (f > 1), 0 on the surface, > 0 outside.
    origin : ndarray of shape (3,)
        Position of node (0, 0, 0); node (i, j, l) is at origin + spacing · (i, j, l).
    spacing : float

    Notes
    -----
    The sign is the field's inside test (exact); the magnitude is the distance to the mesh, whose
    own error is that of marching cubes at `resolution`. The grid is symmetric about the box
    centre (odd node counts), so a sphere's centre is a node.
    """
    if cells < 2:
        raise ValueError(f"avatar '{name}': sdf grid needs >= 2 cells along the longest side, got {cells}")
    if padding < 0:
        raise ValueError(f"avatar '{name}': sdf padding must be >= 0, got {padding}")
    if mesh is None:
        mesh = surface_mesh(metaball, resolution=resolution, name=name)
    lo, hi = mesh.bounds
    spacing = float((hi - lo).max()) / cells
    half = np.ceil((hi - lo) / (2.0 * spacing)).astype(int) + padding
    centre = 0.5 * (lo + hi)
    origin = centre - spacing * half
    shape = tuple(int(2 * h + 1) for h in half)
    nodes = _grid_nodes(origin, spacing, shape)
    k, c = np.asarray(metaball.k, dtype=float), np.asarray(metaball.centers, dtype=float)
    active = k > 0
    # f^(-1/2) <= 1 is f >= 1; the chunked grid kernel is the one the mesher uses
    inside = (radius_field_on_grid(k[active], c[active], origin, spacing, shape) <= 1.0).reshape(-1)
    dist = _grid_distance(mesh, nodes, shape)
    phi = np.where(inside, -dist, dist).reshape(shape)
    return phi, origin, spacing


def clump_spheres(
    metaball: Metaball,
    *,
    cells: int = 40,
    max_error: float = 0.15,
    max_spheres: int = 300,
    resolution: int = 64,
    mesh: trimesh.Trimesh | None = None,
    name: str = "avatar",
):
    """Multi-sphere approximation by greedy largest inscribed spheres.

    Parameters
    ----------
    metaball : Metaball
    cells : int
        Grid cells along the solid's longest side; sphere centres are grid nodes.
    max_error : float
        Stop when |clump volume − solid volume| / solid volume <= max_error.
    max_spheres : int
        Refuse (ValueError) if the bound needs more spheres than this.
    resolution, mesh, name
        As in `signed_distance_grid`.

    Returns
    -------
    centres : ndarray of shape (s, 3)
    radii : ndarray of shape (s,)
    report : dict
        ``volume`` and ``clump_volume`` (node counts times spacing³, so their discretisation errors
        cancel in the ratio), ``volume_error`` (clump/solid − 1, negative when the clump is smaller),
        ``spheres``, ``spacing``.
    """
    if not 0.0 < max_error < 1.0:
        raise ValueError(f"clump max_error must be in (0, 1), got {max_error}")
    if max_spheres < 1:
        raise ValueError(f"clump max_spheres must be >= 1, got {max_spheres}")
    phi, origin, h = signed_distance_grid(metaball, cells=cells, padding=1, resolution=resolution, mesh=mesh, name=name)
    nodes = _grid_nodes(origin, h, phi.shape)
    phi = phi.reshape(-1)
    inside = phi < 0
    n_inside = int(inside.sum())
    if n_inside == 0:
        raise ValueError(f"avatar '{name}': no grid node inside the solid at clump cells={cells}; raise it")
    pts, radius = nodes[inside], -phi[inside]
    covered_in = np.zeros(n_inside, dtype=bool)  # inside nodes under some sphere
    covered_all = np.zeros(len(nodes), dtype=bool)  # any node under some sphere: the clump's volume
    centres, radii = [], []
    error = -1.0
    while abs(error) > max_error:
        if len(radii) == max_spheres:
            raise ValueError(
                f"avatar '{name}': a clump of {max_spheres} spheres still has volume error {error:.3f}, "
                f"beyond the bound {max_error}; raise clump max_spheres or loosen max_volume_error"
            )
        j = int(np.argmax(np.where(covered_in, -np.inf, radius)))
        c, r = pts[j], float(radius[j])
        covered_in |= np.sum((pts - c) ** 2, axis=1) <= r * r
        covered_in[j] = True  # a node on the surface (r ~ 0) must not be picked again
        covered_all |= np.sum((nodes - c) ** 2, axis=1) <= r * r
        centres.append(c)
        radii.append(r)
        error = covered_all.sum() / n_inside - 1.0
    report = {
        "spheres": len(radii),
        "volume": n_inside * h**3,
        "clump_volume": float(covered_all.sum()) * h**3,
        "volume_error": float(error),
        "spacing": h,
    }
    return np.array(centres), np.array(radii), report


# --- the export -----------------------------------------------------------------------------


def export_avatars(
    avatars: AvatarSet,
    folder: str | os.PathLike,
    *,
    format: str,
    resolution: int = 64,
    overwrite: bool = False,
    frame: str = "centred",
    sdf_cells: int = 48,
    sdf_padding: int = 3,
    clump_cells: int = 40,
    clump_max_error: float = 0.15,
    clump_max_spheres: int = 300,
    progress: bool = False,
) -> dict:
    """Write every avatar of `avatars` to `folder` in one `format` (see the module docstring).

    Parameters
    ----------
    avatars : AvatarSet
    folder : path
        Created by this call; refused if it exists unless `overwrite`.
    format : {"stl", "obj", "vtk", "vtu", "metaball", "sdf", "clump"}
    resolution : int
        Marching-cubes cells along each grain's longest side (>= 8).
    overwrite : bool
        Replace an existing `folder` (only once the new one is complete).
    frame : {"centred", "scan"}
        Lengths are always physical; "scan" also puts each grain back where it was in the scan.
    sdf_cells, sdf_padding
        Level-set grid cells along the longest side, and extra nodes on each side.
    clump_cells, clump_max_error, clump_max_spheres
        Clump grid, volume-error bound, sphere budget.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        The manifest also written to ``folder/export.json``: format, frame, units, files, and per
        avatar its volume (and, for clumps, spheres and volume error), plus summary numbers.

    Raises
    ------
    ValueError
        Unknown format or frame, a resolution below 8, an empty set, or an avatar that cannot be
        meshed closed at `resolution`; nothing is written.
    FileExistsError
        `folder` exists and `overwrite` is false.
    """
    from mbgen.progress import progress as progress_bar

    folder = Path(folder)
    fmt = str(format).lower()
    if fmt not in FORMATS:
        raise ValueError(f"export format '{format}' is unknown; choose one of {', '.join(FORMATS)}")
    if frame not in FRAMES:
        raise ValueError(f"export frame '{frame}' is unknown; choose one of {', '.join(FRAMES)}")
    _check_resolution(resolution, "resolution")
    if not isinstance(avatars, AvatarSet):
        raise ValueError(f"export needs an mbgen.AvatarSet, got {type(avatars).__name__}")
    if len(avatars) == 0:
        raise ValueError("export: the avatar set is empty; nothing to export")
    if folder.exists() and not overwrite:
        raise FileExistsError(f"{folder}: already exists; pass overwrite=True (export.overwrite=true) to replace it")

    names = _file_names(avatars.names)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.", suffix=".tmp"))
    try:
        records: list[dict] = []
        files: list[str] = []
        metaball_rows = []
        for i in progress_bar(range(len(avatars)), desc=f"export {fmt}", total=len(avatars), enabled=progress):
            name = avatars.names[i]
            mb = avatar_metaball(avatars, i, frame=frame)
            mesh = surface_mesh(mb, resolution=resolution, name=name)
            record = {"name": name, "file_stem": names[i], "volume": float(mesh.volume), "area": float(mesh.area)}
            if fmt in ("stl", "obj"):
                path = tmp / f"{names[i]}.{fmt}"
                mesh.export(path, file_type=fmt)
                files.append(path.name)
            elif fmt in ("vtk", "vtu"):
                files.append(_write_vtk(mesh, tmp / f"{names[i]}.{fmt}", i))
            elif fmt == "metaball":
                metaball_rows.append(_metaball_row(mb, mesh, name))
            elif fmt == "sdf":
                phi, origin, spacing = signed_distance_grid(
                    mb, cells=sdf_cells, padding=sdf_padding, resolution=resolution, mesh=mesh, name=name
                )
                path = tmp / f"{names[i]}.npz"
                np.savez(
                    path, phi=phi, origin=origin, spacing=np.array(spacing), units=np.array(avatars.units),
                    convention=np.array("signed Euclidean distance to f=1, negative inside"),
                )
                files.append(path.name)
                record.update(spacing=spacing, shape=list(phi.shape))
            elif fmt == "clump":
                centres, radii, rep = clump_spheres(
                    mb, cells=clump_cells, max_error=clump_max_error, max_spheres=clump_max_spheres,
                    resolution=resolution, mesh=mesh, name=name,
                )
                files.append(_write_clump(tmp / f"{names[i]}.txt", name, centres, radii, rep, avatars.units))
                record.update(rep)
            records.append(record)
        if fmt == "metaball":
            files += _write_metaball_files(tmp, metaball_rows, avatars.units)
        if fmt == "clump":
            files.append(_write_clump_table(tmp / "clumps.csv", records))
        settings = {
            "sdf": {"sdf_cells": sdf_cells, "sdf_padding": sdf_padding},
            "clump": {"clump_cells": clump_cells, "clump_max_error": clump_max_error, "clump_max_spheres": clump_max_spheres},
        }.get(fmt, {})
        manifest = _manifest(avatars, fmt, frame, resolution, files, records, settings)
        (tmp / "export.json").write_text(json.dumps(manifest, indent=1))
        _publish(tmp, folder, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    manifest["folder"] = str(folder)
    return manifest


def _check_resolution(resolution, what: str) -> None:
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)):
        raise ValueError(f"export {what} must be an integer number of cells, got {resolution!r}")
    if resolution < MIN_RESOLUTION:
        raise ValueError(
            f"export {what}={resolution} is too coarse to mesh a metaball: need >= {MIN_RESOLUTION} cells "
            "along the grain's longest side"
        )


def _file_names(names: Sequence[str]) -> list[str]:
    """Avatar names made safe as file names, unique (a suffix where two collapse to one)."""
    out, seen = [], set()
    for i, n in enumerate(names):
        stem = re.sub(r"[^A-Za-z0-9._-]+", "_", n).strip("._") or f"avatar_{i:05d}"
        if stem.lower() in seen:
            stem = f"{stem}_{i:05d}"
        seen.add(stem.lower())
        out.append(stem)
    return out


def _publish(tmp: Path, folder: Path, overwrite: bool) -> None:
    """Rename the finished temporary folder into place; an old folder goes only after that."""
    if not folder.exists():
        os.replace(tmp, folder)
        return
    if not overwrite:
        raise FileExistsError(f"{folder}: appeared while exporting; pass overwrite=True to replace it")
    old = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.", suffix=".old"))
    os.rmdir(old)
    os.replace(folder, old)
    os.replace(tmp, folder)
    if old.is_dir():
        shutil.rmtree(old)
    else:
        old.unlink()


def _write_vtk(mesh: trimesh.Trimesh, path: Path, index: int) -> str:
    import meshio

    m = meshio.Mesh(
        points=np.asarray(mesh.vertices, dtype=float),
        cells=[("triangle", np.asarray(mesh.faces, dtype=np.int64))],
        cell_data={"particle": [np.full(len(mesh.faces), index, dtype=np.int32)]},
    )
    if path.suffix == ".vtk":
        meshio.write(path, m, file_format="vtk", binary=True)
    else:
        meshio.write(path, m, file_format="vtu")
    return path.name


def _metaball_row(mb: Metaball, mesh: trimesh.Trimesh, name: str) -> dict:
    centre, rotation, moments = inertia_frame(mesh)
    k, c = np.asarray(mb.k, dtype=float), np.asarray(mb.centers, dtype=float)
    active = k > 0
    body = (c[active] - centre) @ rotation  # p = Rᵀ (x − centre), row-wise
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return {
        "name": name,
        "centre": centre,
        "quaternion": np.array([w, x, y, z]),
        "volume": float(mesh.volume),
        "inertia": moments,
        "metaP": body,
        "metaK": k[active],
    }


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def _write_metaball_files(folder: Path, rows: list[dict], units: str) -> list[str]:
    buf = io.StringIO()
    buf.write(f"# mbgen metaball particles, format version {METABALL_FILE_VERSION}\n")
    buf.write("# field f(x) = sum_i metaK_i / |x - (centre + R(q) metaP_i)|^2; the solid is f >= 1\n")
    buf.write("# metaP: body frame (origin at the centre of mass, axes along the principal axes of inertia)\n")
    buf.write("# quaternion (w, x, y, z) rotates body-frame vectors into the frame; inertia per unit density\n")
    buf.write(f"units {units}\nparticles {len(rows)}\n")
    for r in rows:
        buf.write(f"particle {r['name']}\nn {len(r['metaK'])}\n")
        buf.write(f"centre {_fmt(r['centre'])}\nquaternion {_fmt(r['quaternion'])}\n")
        buf.write(f"volume {r['volume']!r}\ninertia {_fmt(r['inertia'])}\nmetaP\n")
        buf.writelines(f"{_fmt(p)}\n" for p in r["metaP"])
        buf.write("metaK\n")
        buf.writelines(f"{float(k)!r}\n" for k in r["metaK"])
        buf.write("end\n")
    (folder / "metaballs.txt").write_text(buf.getvalue())
    offsets = np.concatenate([[0], np.cumsum([len(r["metaK"]) for r in rows])]).astype(np.int64)
    np.savez(
        folder / "metaballs.npz",
        format_version=np.array(METABALL_FILE_VERSION),
        units=np.array(units),
        names=np.array([r["name"] for r in rows], dtype=str),
        centre=np.array([r["centre"] for r in rows]),
        quaternion=np.array([r["quaternion"] for r in rows]),
        volume=np.array([r["volume"] for r in rows]),
        inertia=np.array([r["inertia"] for r in rows]),
        offsets=offsets,
        metaP=np.concatenate([r["metaP"] for r in rows]).reshape(-1, 3),
        metaK=np.concatenate([r["metaK"] for r in rows]),
    )
    return ["metaballs.txt", "metaballs.npz"]


def read_metaball_file(path: str | os.PathLike) -> list[dict]:
    """Read ``metaballs.txt`` or ``metaballs.npz`` written by the ``metaball`` export.

    Returns
    -------
    list of dict
        Per particle: ``name``, ``centre`` (3,), ``quaternion`` (4,) as (w, x, y, z), ``volume``,
        ``inertia`` (3,), ``metaP`` (n, 3) body frame, ``metaK`` (n,), ``units``.
    """
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            d = {key: z[key] for key in z.files}
        units, o = str(d["units"]), d["offsets"]
        return [
            {
                "name": str(d["names"][i]), "units": units, "centre": d["centre"][i],
                "quaternion": d["quaternion"][i], "volume": float(d["volume"][i]), "inertia": d["inertia"][i],
                "metaP": d["metaP"][o[i] : o[i + 1]], "metaK": d["metaK"][o[i] : o[i + 1]],
            }
            for i in range(len(d["names"]))
        ]
    lines = [ln.split("#", 1)[0].strip() for ln in path.read_text().splitlines()]
    lines = [ln for ln in lines if ln]
    pos, units, out = 0, "", []

    def take(key):
        nonlocal pos
        head, _, rest = lines[pos].partition(" ")
        if head != key:
            raise ValueError(f"{path}: line '{lines[pos]}' where '{key}' was expected")
        pos += 1
        return rest

    units = take("units")
    count = int(take("particles"))
    for _ in range(count):
        rec = {"name": take("particle"), "units": units}
        n = int(take("n"))
        rec["centre"] = np.array(take("centre").split(), dtype=float)
        rec["quaternion"] = np.array(take("quaternion").split(), dtype=float)
        rec["volume"] = float(take("volume"))
        rec["inertia"] = np.array(take("inertia").split(), dtype=float)
        take("metaP")
        rec["metaP"] = np.array([lines[pos + j].split() for j in range(n)], dtype=float).reshape(n, 3)
        pos += n
        take("metaK")
        rec["metaK"] = np.array([lines[pos + j] for j in range(n)], dtype=float)
        pos += n
        take("end")
        out.append(rec)
    return out


def _write_clump(path: Path, name: str, centres, radii, rep: dict, units: str) -> str:
    head = (
        f"# mbgen multi-sphere clump of '{name}': {len(radii)} spheres, x y z r in {units}\n"
        f"# volume error (clump/solid - 1) {rep['volume_error']:.5f} on a grid of spacing {rep['spacing']:.6g}\n"
    )
    body = "".join(f"{_fmt(c)} {float(r)!r}\n" for c, r in zip(centres, radii))
    path.write_text(head + body)
    return path.name


def _write_clump_table(path: Path, records: list[dict]) -> str:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["name", "spheres", "volume", "clump_volume", "volume_error"])
        for r in records:
            w.writerow([r["name"], r["spheres"], repr(r["volume"]), repr(r["clump_volume"]), repr(r["volume_error"])])
    return path.name


def _manifest(avatars, fmt, frame, resolution, files, records, settings) -> dict:
    summary = {"count": len(records), "volume_mean": float(np.mean([r["volume"] for r in records]))}
    if fmt == "clump":
        err = np.array([r["volume_error"] for r in records])
        summary.update(
            clump_volume_error_mean=float(err.mean()),
            clump_volume_error_max_abs=float(np.abs(err).max()),
            clump_spheres_mean=float(np.mean([r["spheres"] for r in records])),
        )
    return {
        "format": fmt,
        "frame": frame,
        "resolution": resolution,
        "units": avatars.units,
        "source": avatars.source,
        "settings": settings,
        "summary": summary,
        "files": files,
        "avatars": records,
    }
