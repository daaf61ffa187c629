"""Export avatars to the files DEM codes and viewers read.

`export_avatars(avatars, folder, format=...)` writes one folder per (avatar set, format), through a
temporary folder that is renamed into place only when every file is written, so a failed export
leaves nothing that looks complete.

Units and frame
---------------
Every length is physical, in ``units`` (default ``m``: SI, as LIGGGHTS, YADE and LS-DEM expect);
the avatars' own unit is converted (µm data is written in metres unless ``units="um"``). Masses are
``density`` (kg/m³) times the volume, in kg; inertias in kg·units². One frame serves every format:
the grain's **body frame**, origin at its centre of mass, axes along its principal axes of inertia
(ascending moments, right-handed), as DEM codes define a particle. ``grains.csv`` says where each
grain sat in the scan: scan point = centre + R(q) · body point. With ``frame="scan"`` the meshes, level
sets and clump lists are written at that place instead; the DEM templates (``metaball``,
``liggghts``, ``yade``, ``lsdem``, ``comflusom``) are always in the body frame, which is what those
codes take. Each file says its units and frame in its header (or, for formats that have no room for
one, in ``export.json``).

Every folder holds, besides the format's files:

``grains.csv``
    One row per grain: name, file stem, volume, mass, equivalent diameter (6V/π)^(1/3), centre of
    mass in the scan (x, y, z), the body-to-scan quaternion (qw, qx, qy, qz), principal moments of
    inertia I1 ≤ I2 ≤ I3 (kg·units², about the centre of mass). Units are in the column names.
``size_distribution.csv``
    ``size_bins`` geometric bins of equivalent diameter: bounds, grain count, mass, mass fraction
    and cumulative mass fraction passing (finer than the upper bound), as an insertion script or a
    grading curve needs.
``export.json``
    What was written, the settings, units, frame, and per-grain records (clump errors included).

Formats
-------
``stl``, ``obj``
    One closed triangle mesh of the f = 1 surface per avatar, marching cubes at ``resolution`` cells
    along the grain's longest side (`mbgen.metaball.mesh_metaball`). A mesh that is not watertight
    is refused, not written.
``vtk``, ``vtu``
    The same meshes for ParaView (meshio); cell data ``particle`` holds the avatar's index.
``metaball``
    ``metaballs.txt`` / ``metaballs.npz``: per particle its control points ``metaP`` (body frame)
    and weights ``metaK``, centre, quaternion, volume and inertia per unit density, in the layout of
    ComFluSoM's metaball particles (see `read_metaball_file`).
``comflusom``
    ``comflusom_grains.h``: a C++ header for ComFluSoM's DEM, one call per grain of
    ``DEM::AddMetaball(int tag, double dis, vector<Vector3d>& metaP, VectorXd& metaK, double rho)``
    (its signature in peizhang-cn/ComFluSoM, Library/DEM/DEM.h; ``DEM_PARTICLE::SetMetaball``
    meshes the field f = Σ k/|x − p|² itself and moves the particle to its own principal frame,
    which the body frame already is). ComFluSoM has no file reader; this header is the glue.
``sdf``
    A level-set grid per avatar, ``<name>.npz`` with ``phi`` (nx, ny, nz), ``origin``, ``spacing``,
    ``units``, ``frame``: the Euclidean signed distance to the surface, negative inside. The sign
    comes from the field (exact), the magnitude is the point-to-triangle distance to the f = 1 mesh,
    with candidate triangles from the nearest mesh vertices (a KD-tree), fast enough for thousands
    of grains. The grid spans the solid's box plus ``sdf_padding`` nodes, ``sdf_cells`` cells along
    its longest side.
``lsdem``
    LS-DEM grain files: ``grainproperty<i>.dat`` per grain and ``morphologyIDs.dat`` (count, then one
    morphology id per line), in the line layout LS-DEM's ``generateGrainsFromFiles`` reads
    (readInputFile.h of the LS-DEM codes: mass; principal moments of inertia; centre of mass in
    level-set grid coordinates; number of surface points; the points on one line; bounding-sphere
    radius; level-set dimensions; the level-set values on one line, x fastest; kn; ks; mu), in 3-D.
    The level set is the signed distance above on a grid of ``lsdem_cells`` cells; its spacing is
    in ``export.json`` and ``lsdem_grid.csv``.
``clump``
    A multi-sphere clump per avatar: ``<name>.txt`` (``#`` header, then ``x y z r`` per sphere) and
    ``clumps.csv`` (spheres, solid and union volume, volume and inertia errors, whether the bounds
    were met). See `clump_spheres` for how the spheres are chosen and measured.
``liggghts``
    ``liggghts_templates.in``: one ``fix ... particletemplate/multisphere`` per grain (its spheres,
    ``type`` k, and the grain's own ``mass`` and ``inertia_tensor`` with ``use_density``, so LIGGGHTS
    takes the solid's mass properties rather than its Monte-Carlo estimate of the union) and one
    ``fix ... particledistribution/discrete`` with the grains' mass fractions, following the
    LIGGGHTS-PUBLIC docs of both commands (a one-sphere clump is a ``particletemplate/sphere``:
    multisphere templates need at least two spheres).
``yade``
    ``yade_clumps.py``: a YADE script with the clumps and ``add_grain(i, position, material)``,
    which calls ``O.bodies.appendClumped([sphere(c, r, material=...), ...], discretization=...)``
    and then sets the clump's ``state.mass`` and ``state.inertia`` to the grain's (YADE sums
    overlapping spheres unless told otherwise); run as a script, it places every grain in a row.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from mbgen.io import dem_files
from mbgen.io.dem_files import quaternion_wxyz
from mbgen.grid import radius_field_on_grid
from mbgen.io.options import LENGTH_UNITS
from mbgen.metaball import AvatarSet, Metaball

__all__ = [
    "FORMATS",
    "FRAMES",
    "MIN_RESOLUTION",
    "BodyGrain",
    "avatar_metaball",
    "body_frame_grain",
    "clump_spheres",
    "convert_units",
    "export_avatars",
    "inertia_frame",
    "read_metaball_file",
    "select_avatars",
    "signed_distance_grid",
    "surface_mesh",
]

log = logging.getLogger(__name__)

FORMATS = ("stl", "obj", "vtk", "vtu", "metaball", "sdf", "clump", "liggghts", "yade", "lsdem", "comflusom")
FRAMES = ("body", "scan")
# formats whose files hold particles defined in their own body frame, whatever `frame` says
_TEMPLATE_FORMATS = ("metaball", "liggghts", "yade", "lsdem", "comflusom")
# mesh_metaball's own floor: below 8 cells the marching-cubes box cannot hold a closed surface
MIN_RESOLUTION = 8
METABALL_FILE_VERSION = 2
# metres per unit: the units the grains are read in (a voxel has no length in metres), and
# "micron", which export.units also takes; any other unit is only kept as it is
_METRES = {**{u: f for u, f in LENGTH_UNITS.items() if f is not None}, "micron": 1e-6}


def convert_units(avatars: AvatarSet, units: str) -> AvatarSet:
    """The set with its lengths in `units` (scale and translation multiplied by the factor).

    Raises ValueError naming both units when the set's unit is not one of m, cm, mm, um (µm,
    micron), nm and differs from `units`: an avatar in voxels has no known length in metres.
    """
    src, dst = str(avatars.units), str(units)
    if src == dst:
        return avatars
    if src not in _METRES or dst not in _METRES:
        known = ", ".join(_METRES)
        raise ValueError(
            f"export.units='{dst}': cannot convert the avatars' unit '{src}' to it; known units are {known} "
            f"(or export.units={src} to keep the avatars' own)"
        )
    f = _METRES[src] / _METRES[dst]
    return dataclasses.replace(avatars, scale=avatars.scale * f, translation=avatars.translation * f, units=dst)


def _kg_per_unit3(units: str) -> float:
    """Mass of one units³ at density 1 kg/m³; 1 where the unit has no length in metres."""
    return _METRES.get(str(units), 1.0) ** 3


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


@dataclasses.dataclass
class BodyGrain:
    """One avatar in its body frame, with what every format needs.

    Attributes
    ----------
    name, stem : str
        The avatar's name and its file-safe stem.
    body : Metaball
        Active control points in the body frame (origin at the centre of mass, principal axes).
    mesh : trimesh.Trimesh
        The f = 1 surface in the body frame.
    centre : ndarray of shape (3,)
        Centre of mass in scan coordinates.
    rotation : ndarray of shape (3, 3)
        Body to scan: scan point = centre + rotation @ body point.
    moments : ndarray of shape (3,)
        Principal moments per unit density (length^5), ascending.
    volume, area : float
    """

    name: str
    stem: str
    body: Metaball
    mesh: trimesh.Trimesh
    centre: np.ndarray
    rotation: np.ndarray
    moments: np.ndarray
    volume: float
    area: float

    def to_scan(self, points) -> np.ndarray:
        """Body-frame points (n, 3) in scan coordinates."""
        return self.centre + np.asarray(points, dtype=float) @ self.rotation.T

    def in_frame(self, frame: str) -> tuple[Metaball, trimesh.Trimesh]:
        """The metaball and mesh in `frame` ("body" or "scan")."""
        if frame == "body":
            return self.body, self.mesh
        mesh = self.mesh.copy()
        mesh.vertices = self.to_scan(self.mesh.vertices)
        return Metaball(k=self.body.k, centers=self.to_scan(self.body.centers)), mesh


def body_frame_grain(avatars: AvatarSet, i: int, *, resolution: int, stem: str | None = None) -> BodyGrain:
    """Avatar i of `avatars` (in its own units) moved into its body frame; see `BodyGrain`."""
    name = avatars.names[i]
    mb = avatar_metaball(avatars, i, frame="centred")
    mesh = surface_mesh(mb, resolution=resolution, name=name)
    centre, rotation, moments = inertia_frame(mesh)
    k, c = np.asarray(mb.k, dtype=float), np.asarray(mb.centers, dtype=float)
    active = k > 0
    body = Metaball(k=k[active], centers=(c[active] - centre) @ rotation)  # p = Rᵀ (x − centre), row-wise
    body_mesh = mesh.copy()
    body_mesh.vertices = (np.asarray(mesh.vertices) - centre) @ rotation  # a rotation keeps the winding
    return BodyGrain(
        name=name, stem=stem or name, body=body, mesh=body_mesh,
        centre=np.asarray(avatars.translation[i], dtype=float) + centre, rotation=rotation, moments=moments,
        volume=float(mesh.volume), area=float(mesh.area),
    )


def _mass_properties(mask: np.ndarray, axes, cell_volume: float):
    """Volume, centre and principal moments (ascending, per unit density) of the cells in `mask`
    (a 3-D boolean grid whose cell centres are on `axes`), from sums along the grid's axes."""
    sxy, sxz, syz = mask.sum(axis=2), mask.sum(axis=1), mask.sum(axis=0)
    n = int(sxy.sum())
    if n == 0:
        return 0.0, np.zeros(3), np.zeros(3)
    X, Y, Z = (np.asarray(a, dtype=float) for a in axes)
    cx, cy, cz = sxy.sum(axis=1), sxy.sum(axis=0), sxz.sum(axis=0)
    first = np.array([X @ cx, Y @ cy, Z @ cz]) / n
    raw = np.empty((3, 3))
    raw[0, 0], raw[1, 1], raw[2, 2] = (X**2) @ cx, (Y**2) @ cy, (Z**2) @ cz
    raw[0, 1] = raw[1, 0] = X @ sxy @ Y
    raw[0, 2] = raw[2, 0] = X @ sxz @ Z
    raw[1, 2] = raw[2, 1] = Y @ syz @ Z
    second = (raw / n - np.outer(first, first)) * n * cell_volume  # ∫ r rᵀ dV about the centre
    tensor = np.trace(second) * np.eye(3) - second
    return n * cell_volume, first, np.linalg.eigvalsh(tensor)


def clump_spheres(
    metaball: Metaball,
    *,
    cells: int = 40,
    check_cells: int = 80,
    max_volume_error: float = 0.03,
    max_inertia_error: float = 0.05,
    min_iou: float = 0.0,
    max_spheres: int = 400,
    resolution: int = 64,
    mesh: trimesh.Trimesh | None = None,
    name: str = "avatar",
):
    """Multi-sphere clump whose union matches the solid's volume and principal inertia.

    Sphere centres are inside cells of a lattice with ``cells`` cells along the longest side, taken
    greedily: each new sphere sits on the not yet covered cell farthest from the surface (scipy's
    Euclidean distance transform), with that distance as its radius (so it is inscribed). Inscribed
    spheres leave a thin shell under the surface unfilled, which fills only slowly (random blobs:
    -23 % with 2 spheres, -15 % with about 60), so after each sphere every radius is grown by one
    common amount δ, the smallest at which the union's volume reaches the solid's. The union is
    measured as a union, not summed: the solid and the union are both sampled at the cell centres of
    a finer grid (``check_cells`` along the longest side, the box padded by 10 %), and the union's
    volume, centre and principal moments are those of the sampled cells inside any sphere. Spheres
    are added until the volume error and the largest relative error of the three principal moments
    are within their bounds, or ``max_spheres`` is reached (or no candidate node is left); then the
    clump is returned with ``within_bounds = False`` (the caller warns and flags it).

    Parameters
    ----------
    metaball : Metaball
        In the frame the spheres should be in (the body frame for DEM templates).
    cells, check_cells : int
        Candidate-centre grid and measuring grid, cells along the solid's longest side.
    max_volume_error, max_inertia_error : float
        Bounds on |V_union / V_solid − 1| and max_k |I_k,union / I_k,solid − 1|.
    min_iou : float
        Optional bound on the shape: the union's intersection over union with the solid (sampled
        cells). The two bounds above are met with few spheres (a handful on sand-like grains, IoU
        about 0.8); asking for 0.9 or more takes tens to hundreds.
    max_spheres : int
        Sphere cap.
    resolution, mesh, name
        The f = 1 mesh (made at `resolution` when not given) sets the box; `name` is for errors.

    Returns
    -------
    centres : ndarray of shape (s, 3)
    radii : ndarray of shape (s,)
        Inscribed radius plus δ.
    report : dict
        ``spheres``; ``solid_volume`` and ``clump_volume`` (measuring grid); ``volume_error``;
        ``moments`` and ``clump_moments`` (per unit density, ascending); ``inertia_error`` (max
        relative); ``centre_offset`` (union's centre of mass from the solid's, over the equivalent
        diameter); ``iou`` (sampled cells); ``inflation`` (δ over the equivalent diameter);
        ``spacing`` (measuring grid); ``within_bounds``.
    """
    if not 0.0 < max_volume_error < 1.0:
        raise ValueError(f"clump max_volume_error must be in (0, 1), got {max_volume_error}")
    if not 0.0 < max_inertia_error < 1.0:
        raise ValueError(f"clump max_inertia_error must be in (0, 1), got {max_inertia_error}")
    if max_spheres < 1:
        raise ValueError(f"clump max_spheres must be >= 1, got {max_spheres}")
    if not 0.0 <= min_iou < 1.0:
        raise ValueError(f"clump min_iou must be in [0, 1), got {min_iou}")
    if check_cells < 8:
        raise ValueError(f"clump check_cells must be >= 8, got {check_cells}")
    if mesh is None:
        mesh = surface_mesh(metaball, resolution=resolution, name=name)
    lo, hi = np.asarray(mesh.bounds[0], float), np.asarray(mesh.bounds[1], float)
    longest = float((hi - lo).max())
    he = longest / check_cells
    pad = 0.10 * longest
    shape = tuple(int(n) for n in np.ceil((hi - lo + 2 * pad) / he))
    start = lo - pad + 0.5 * he  # cell centres
    axes = [start[d] + he * np.arange(shape[d]) for d in range(3)]
    k, c = np.asarray(metaball.k, dtype=float), np.asarray(metaball.centers, dtype=float)
    solid = (radius_field_on_grid(k[k > 0], c[k > 0], start, he, shape) <= 1.0).reshape(shape)
    n_solid = int(solid.sum())
    if n_solid == 0:
        raise ValueError(f"avatar '{name}': no measuring cell inside the solid at clump check_cells={check_cells}")
    cell = he**3
    v_solid, c_solid, m_solid = _mass_properties(solid, axes, cell)
    d_eq = (6.0 * v_solid / np.pi) ** (1.0 / 3.0)

    # candidate centres: inside cells on a `cells` lattice; their inscribed radius is the distance
    # to the nearest outside cell centre less half a cell (the surface lies between the two). The
    # exact distance is not needed: the common growth below absorbs its error.
    from scipy import ndimage

    stride = max(1, round(check_cells / cells))
    depth = ndimage.distance_transform_edt(solid) * he - 0.5 * he
    # the lattice goes through the deepest cell, so a sphere's centre is a candidate
    deepest = np.unravel_index(int(np.argmax(np.where(solid, depth, -np.inf))), shape)
    sub = tuple(slice(int(deepest[d]) % stride, None, stride) for d in range(3))
    keep = solid[sub] & (depth[sub] > 0)
    if not keep.any():
        raise ValueError(f"avatar '{name}': no candidate sphere centre inside the solid at clump cells={cells}; raise it")
    ci = np.nonzero(keep)
    cand = np.stack([axes[d][sub[d]][ci[d]] for d in range(3)], axis=1)
    cand_r = depth[sub][keep]

    # gap(x) = min over spheres of |x − c_i| − r_i, kept only below `cap`: a growth δ that large
    # would reach out of the measuring box, so larger gaps never matter and each sphere only
    # touches the cells within r + cap of its centre
    cap = pad - he
    gap = np.full(shape, cap)
    covered = np.zeros(len(cand), dtype=bool)
    centres, radii = [], []
    report: dict = {}
    delta = 0.0
    while True:
        free = np.where(covered, -np.inf, cand_r)
        j = int(np.argmax(free))
        if not np.isfinite(free[j]):
            break  # every candidate node is covered; no sphere left to add
        cj, rj = cand[j], float(cand_r[j])
        covered |= np.sum((cand - cj) ** 2, axis=1) <= rj * rj
        covered[j] = True  # a node on the surface (r ~ 0) must not be picked again
        box = []
        for d in range(3):
            i0 = max(int(np.floor((cj[d] - rj - cap - start[d]) / he)), 0)
            i1 = min(int(np.ceil((cj[d] + rj + cap - start[d]) / he)) + 1, shape[d])
            box.append(slice(i0, i1))
        dx, dy, dz = (axes[d][box[d]] - cj[d] for d in range(3))
        dist = np.sqrt(dx[:, None, None] ** 2 + dy[None, :, None] ** 2 + dz[None, None, :] ** 2) - rj
        np.minimum(gap[tuple(box)], dist, out=gap[tuple(box)])
        centres.append(cj)
        radii.append(rj)
        # the common growth that gives the union exactly the solid's number of cells; a radius
        # may not shrink below half its inscribed value
        delta = max(float(np.partition(gap.reshape(-1), n_solid - 1)[n_solid - 1]), -0.5 * min(radii))
        union = gap <= delta
        v_u, c_u, m_u = _mass_properties(union, axes, cell)
        vol_err = v_u / v_solid - 1.0
        inertia_err = float(np.max(np.abs(m_u / m_solid - 1.0)))
        report = {
            "spheres": len(radii),
            "solid_volume": v_solid,
            "clump_volume": v_u,
            "volume_error": float(vol_err),
            "moments": m_solid.tolist(),
            "clump_moments": m_u.tolist(),
            "inertia_error": inertia_err,
            "centre_offset": float(np.linalg.norm(c_u - c_solid) / d_eq),
            "iou": float(np.sum(union & solid) / np.sum(union | solid)),
            "inflation": float(delta / d_eq),
            "spacing": he,
            # a growth up to the cap could reach out of the measuring box: not trusted
            "within_bounds": bool(
                abs(vol_err) <= max_volume_error and inertia_err <= max_inertia_error and delta < cap
                and float(np.sum(union & solid) / np.sum(union | solid)) >= min_iou
            ),
        }
        if report["within_bounds"] or len(radii) >= max_spheres:
            break
    return np.array(centres), np.array(radii) + delta, report


# --- selection ------------------------------------------------------------------------------


def select_avatars(
    avatars: AvatarSet,
    *,
    first: int | None = None,
    indices: Sequence[int] | None = None,
    feature: str | None = None,
    range: Sequence[float] | None = None,
    resolution: int = 64,
) -> np.ndarray:
    """Indices of the avatars to export: the first N, given indices, and/or a feature range.

    Applied in that order, each to what the one before left. `feature` is a shape feature of
    `mbgen.features` (key or alias), measured on the f = 1 mesh at `resolution` in the set's units;
    `range` is its inclusive [low, high]. Raises ValueError naming the ``export.select`` key for an
    index out of range, a range without a feature (or the reverse), or an empty selection.
    """
    from mbgen.features import feature_key, shape_features

    idx = np.arange(len(avatars))
    if first is not None:
        if int(first) < 1:
            raise ValueError(f"export.select.first must be >= 1, got {first}")
        idx = idx[: int(first)]
    if indices is not None:
        want = np.asarray(list(indices), dtype=np.int64).reshape(-1)
        bad = want[(want < 0) | (want >= len(idx))]
        if len(bad):
            raise ValueError(f"export.select.indices: {bad.tolist()} out of range for {len(idx)} avatars")
        idx = idx[want]
    if (feature is None) != (range is None):
        raise ValueError("export.select.feature and export.select.range go together: give both or neither")
    if feature is not None:
        key = feature_key(feature, "export.select.feature")
        lo_hi = [float(v) for v in range]
        if len(lo_hi) != 2 or lo_hi[0] > lo_hi[1]:
            raise ValueError(f"export.select.range must be [low, high] with low <= high, got {list(range)}")
        values = []
        for i in idx:
            mesh = surface_mesh(avatar_metaball(avatars, int(i)), resolution=resolution, name=avatars.names[i])
            if key in ("V", "A", "Dn"):  # no need for the projections
                v = float(mesh.volume)
                values.append({"V": v, "A": float(mesh.area), "Dn": (6.0 * v / np.pi) ** (1.0 / 3.0)}[key])
            else:
                values.append(shape_features(mesh)[key])
        values = np.asarray(values)
        idx = idx[(values >= lo_hi[0]) & (values <= lo_hi[1])]
    if len(idx) == 0:
        raise ValueError(f"export.select: no avatar left of {len(avatars)} (first={first}, indices={indices}, "
                         f"feature={feature}, range={range}); nothing to export")
    return idx


# --- the export -----------------------------------------------------------------------------


def export_avatars(
    avatars: AvatarSet,
    folder: str | os.PathLike,
    *,
    format: str,
    units: str = "m",
    density: float = 2650.0,
    frame: str = "body",
    resolution: int = 64,
    overwrite: bool = False,
    select: dict | None = None,
    size_bins: int = 10,
    sdf_cells: int = 48,
    sdf_padding: int = 3,
    clump_cells: int = 40,
    clump_check_cells: int = 80,
    clump_max_error: float = 0.03,
    clump_max_inertia_error: float = 0.05,
    clump_min_iou: float = 0.0,
    clump_max_spheres: int = 400,
    liggghts_atom_type: int = 1,
    liggghts_ntry: int = 1000000,
    yade_discretization: int = 30,
    lsdem_cells: int = 40,
    lsdem_padding: int = 2,
    lsdem_points: int = 1000,
    lsdem_contact: tuple[float, float, float] = (30000.0, 27000.0, 0.4),
    seed: int = 0,
    progress: bool = False,
) -> dict:
    """Write the avatars of `avatars` to `folder` in one `format` (see the module docstring).

    Parameters
    ----------
    avatars : AvatarSet
    folder : path
        Created by this call; refused if it exists unless `overwrite`.
    format : str
        One of `FORMATS`.
    units : str
        Length unit of the files (the set's lengths are converted, `convert_units`).
    density : float
        kg/m³, for masses and inertias.
    frame : {"body", "scan"}
        See the module docstring.
    resolution : int
        Marching-cubes cells along each grain's longest side (>= 8).
    overwrite : bool
        Replace an existing `folder` (only once the new one is complete).
    select : dict, optional
        Keyword arguments of `select_avatars` (first, indices, feature, range).
    size_bins : int
        Bins of ``size_distribution.csv``.
    sdf_cells, sdf_padding
        Level-set grid of the ``sdf`` format.
    clump_cells, clump_check_cells, clump_max_error, clump_max_inertia_error, clump_min_iou, clump_max_spheres
        `clump_spheres` settings (``clump``, ``liggghts``, ``yade``).
    liggghts_atom_type, liggghts_ntry
        Atom type and Monte-Carlo tries of the LIGGGHTS templates.
    yade_discretization : int
        ``discretization`` of YADE's appendClumped.
    lsdem_cells, lsdem_padding, lsdem_points, lsdem_contact
        LS-DEM level-set grid, surface nodes per grain, and (kn, ks, mu).
    seed : int
        Seed of the LS-DEM surface-node sampling.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        The manifest also written to ``folder/export.json``.

    Raises
    ------
    ValueError
        Unknown format or frame, units that cannot be converted, a resolution below 8, an empty
        set or selection, or an avatar that cannot be meshed closed at `resolution`; nothing is
        written. A clump that misses its bounds is not an error: it is written, logged as a
        warning naming the grain, and listed under ``clumps_out_of_bounds`` in the manifest.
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
    if not density > 0:
        raise ValueError(f"export density must be > 0 kg/m³, got {density}")
    if folder.exists() and not overwrite:
        raise FileExistsError(f"{folder}: already exists; pass overwrite=True (export.overwrite=true) to replace it")
    avatars = convert_units(avatars, units)
    chosen = select_avatars(avatars, resolution=resolution, **(select or {}))
    avatars = avatars.take(chosen)
    names = _file_names(avatars.names)
    kg = density * _kg_per_unit3(units)  # kg per units³
    frame_of = "body" if fmt in _TEMPLATE_FORMATS else frame
    clump_settings = {
        "cells": clump_cells, "check_cells": clump_check_cells, "max_volume_error": clump_max_error,
        "max_inertia_error": clump_max_inertia_error, "min_iou": clump_min_iou, "max_spheres": clump_max_spheres,
        "resolution": resolution,
    }

    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.", suffix=".tmp"))
    try:
        records: list[dict] = []
        grains: list[BodyGrain] = []
        files: list[str] = []
        rows = []  # per-format rows collected for the files written once at the end
        for i in progress_bar(range(len(avatars)), desc=f"export {fmt}", total=len(avatars), enabled=progress):
            g = body_frame_grain(avatars, i, resolution=resolution, stem=names[i])
            grains.append(g)
            record = {"name": g.name, "file_stem": g.stem, "index": int(chosen[i]), "volume": g.volume, "area": g.area}
            mb, mesh = g.in_frame(frame_of)
            if fmt in ("stl", "obj"):
                files.append(_write_mesh(mesh, tmp / f"{g.stem}.{fmt}", g.name, units, frame_of))
            elif fmt in ("vtk", "vtu"):
                files.append(_write_vtk(mesh, tmp / f"{g.stem}.{fmt}", i))
            elif fmt in ("metaball", "comflusom"):
                rows.append(g)
            elif fmt == "sdf":
                phi, origin, spacing = signed_distance_grid(
                    mb, cells=sdf_cells, padding=sdf_padding, resolution=resolution, mesh=mesh, name=g.name
                )
                path = tmp / f"{g.stem}.npz"
                np.savez(
                    path, phi=phi, origin=origin, spacing=np.array(spacing), units=np.array(units),
                    frame=np.array(_frame_text(frame_of)),
                    convention=np.array("signed Euclidean distance to f=1, negative inside; node (i,j,l) at origin + spacing*(i,j,l)"),
                )
                files.append(path.name)
                record.update(spacing=spacing, shape=list(phi.shape))
            elif fmt == "lsdem":
                phi, origin, spacing = signed_distance_grid(
                    g.body, cells=lsdem_cells, padding=lsdem_padding, resolution=resolution, mesh=g.mesh, name=g.name
                )
                points = np.asarray(trimesh.sample.sample_surface_even(g.mesh, lsdem_points, seed=seed + i)[0])
                files.append(dem_files.write_lsdem_grain(
                    tmp / f"grainproperty{i}.dat", mass=g.volume * kg, moments=g.moments * kg, phi=phi,
                    origin=origin, spacing=spacing, points=points, contact=lsdem_contact,
                ))
                record.update(spacing=spacing, shape=list(phi.shape), points=len(points), morphology_id=i)
                rows.append({"id": i, "name": g.name, "spacing": spacing, "origin": origin, "shape": phi.shape})
            elif fmt in ("clump", "liggghts", "yade"):
                centres, radii, rep = clump_spheres(g.body, mesh=g.mesh, name=g.name, **clump_settings)
                if not rep["within_bounds"]:
                    log.warning(
                        "export %s: grain '%s' clump of %d spheres (the cap is %d) misses its bounds: volume error "
                        "%.3f (bound %.3f), inertia error %.3f (bound %.3f); written, and flagged in clumps.csv/export.json",
                        fmt, g.name, rep["spheres"], clump_max_spheres, rep["volume_error"], clump_max_error,
                        rep["inertia_error"], clump_max_inertia_error,
                    )
                record.update(rep)
                if fmt == "clump":
                    out_c = g.to_scan(centres) if frame_of == "scan" else centres
                    files.append(_write_clump(tmp / f"{g.stem}.txt", g.name, out_c, radii, rep, units, frame_of))
                rows.append((g, centres, radii))
            records.append(record)
        if fmt == "metaball":
            files += _write_metaball_files(tmp, rows, units)
        elif fmt == "comflusom":
            files.append(dem_files.write_comflusom(tmp / "comflusom_grains.h", rows, units=units, density=density))
        elif fmt == "lsdem":
            files += dem_files.write_lsdem_index(tmp, rows, units=units)
        elif fmt == "clump":
            files.append(_write_clump_table(tmp / "clumps.csv", records))
        elif fmt == "liggghts":
            files.append(dem_files.write_liggghts(
                tmp / "liggghts_templates.in", rows, units=units, density=density, kg=kg,
                atom_type=liggghts_atom_type, ntry=liggghts_ntry,
            ))
        elif fmt == "yade":
            files.append(dem_files.write_yade(
                tmp / "yade_clumps.py", rows, units=units, density=density, kg=kg, discretization=yade_discretization,
            ))
        files.append(dem_files.write_grain_table(tmp / "grains.csv", grains, units=units, kg=kg))
        files.append(dem_files.write_size_distribution(tmp / "size_distribution.csv", grains, units=units, kg=kg, bins=size_bins))
        settings = {
            "sdf": {"sdf_cells": sdf_cells, "sdf_padding": sdf_padding},
            "lsdem": {"lsdem_cells": lsdem_cells, "lsdem_padding": lsdem_padding, "lsdem_points": lsdem_points,
                      "kn": lsdem_contact[0], "ks": lsdem_contact[1], "mu": lsdem_contact[2]},
            "liggghts": {"atom_type": liggghts_atom_type, "ntry": liggghts_ntry},
            "yade": {"discretization": yade_discretization},
        }.get(fmt, {})
        if fmt in ("clump", "liggghts", "yade"):
            settings["clump"] = clump_settings
        manifest = _manifest(avatars, fmt, frame_of, resolution, files, records, settings, density=density, select=select)
        (tmp / "export.json").write_text(json.dumps(manifest, indent=1))
        _publish(tmp, folder, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    manifest["folder"] = str(folder)
    return manifest


def _frame_text(frame: str) -> str:
    if frame == "body":
        return "body frame: origin at the centre of mass, axes along the principal axes of inertia (ascending)"
    return "scan frame: where the grain sat in the scan (scan point = centre + R(q) body point, grains.csv)"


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


def _write_mesh(mesh: trimesh.Trimesh, path: Path, name: str, units: str, frame: str) -> str:
    """STL or OBJ with the units and frame in the file: OBJ comment lines, or the 80-byte header of
    a binary STL (which readers skip; it must not start with "solid", the ASCII STL keyword)."""
    head = f"mbgen grain '{name}', lengths in {units}, {_frame_text(frame)}"
    if path.suffix == ".obj":
        path.write_text(f"# {head}\n" + mesh.export(file_type="obj"))
    else:
        data = bytearray(mesh.export(file_type="stl"))
        data[:80] = head.encode("ascii", "replace")[:80].ljust(80, b" ")
        path.write_bytes(bytes(data))
    return path.name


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


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def _write_metaball_files(folder: Path, grains: list[BodyGrain], units: str) -> list[str]:
    buf = io.StringIO()
    buf.write(f"# mbgen metaball particles, format version {METABALL_FILE_VERSION}, lengths in {units}\n")
    buf.write("# field f(x) = sum_i metaK_i / |x - (centre + R(q) metaP_i)|^2; the solid is f >= 1\n")
    buf.write("# metaP: body frame (origin at the centre of mass, axes along the principal axes of inertia)\n")
    buf.write("# centre: centre of mass in the scan; quaternion (w, x, y, z) rotates body-frame vectors into the scan\n")
    buf.write("# volume in units^3; inertia: principal moments per unit density (units^5), ascending\n")
    buf.write(f"units {units}\nparticles {len(grains)}\n")
    for g in grains:
        buf.write(f"particle {g.name}\nn {len(g.body.k)}\n")
        buf.write(f"centre {_fmt(g.centre)}\nquaternion {_fmt(quaternion_wxyz(g.rotation))}\n")
        buf.write(f"volume {g.volume!r}\ninertia {_fmt(g.moments)}\nmetaP\n")
        buf.writelines(f"{_fmt(p)}\n" for p in g.body.centers)
        buf.write("metaK\n")
        buf.writelines(f"{float(k)!r}\n" for k in g.body.k)
        buf.write("end\n")
    (folder / "metaballs.txt").write_text(buf.getvalue())
    offsets = np.concatenate([[0], np.cumsum([len(g.body.k) for g in grains])]).astype(np.int64)
    np.savez(
        folder / "metaballs.npz",
        format_version=np.array(METABALL_FILE_VERSION),
        units=np.array(units),
        frame=np.array(_frame_text("body")),
        names=np.array([g.name for g in grains], dtype=str),
        centre=np.array([g.centre for g in grains]),
        quaternion=np.array([quaternion_wxyz(g.rotation) for g in grains]),
        volume=np.array([g.volume for g in grains]),
        inertia=np.array([g.moments for g in grains]),
        offsets=offsets,
        metaP=np.concatenate([np.asarray(g.body.centers) for g in grains]).reshape(-1, 3),
        metaK=np.concatenate([np.asarray(g.body.k) for g in grains]),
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


def _write_clump(path: Path, name: str, centres, radii, rep: dict, units: str, frame: str) -> str:
    head = (
        f"# mbgen multi-sphere clump of '{name}': {len(radii)} spheres, x y z r in {units}\n"
        f"# {_frame_text(frame)}\n"
        f"# union (measured on a grid of spacing {rep['spacing']:.6g}, overlaps counted once): volume error "
        f"{rep['volume_error']:.5f}, principal-inertia error {rep['inertia_error']:.5f}, "
        f"within bounds: {'yes' if rep['within_bounds'] else 'NO'}\n"
    )
    body = "".join(f"{_fmt(c)} {float(r)!r}\n" for c, r in zip(centres, radii))
    path.write_text(head + body)
    return path.name


_CLUMP_COLUMNS = ("spheres", "volume", "solid_volume", "clump_volume", "volume_error", "inertia_error", "centre_offset", "iou",
                  "inflation", "within_bounds")


def _write_clump_table(path: Path, records: list[dict]) -> str:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["name", *_CLUMP_COLUMNS])
        for r in records:
            w.writerow([r["name"], *(repr(r[c]) if isinstance(r[c], float) else r[c] for c in _CLUMP_COLUMNS)])
    return path.name


def _manifest(avatars, fmt, frame, resolution, files, records, settings, *, density, select) -> dict:
    summary = {"count": len(records), "volume_mean": float(np.mean([r["volume"] for r in records]))}
    out_of_bounds = []
    if fmt in ("clump", "liggghts", "yade"):
        err = np.array([r["volume_error"] for r in records])
        ierr = np.array([r["inertia_error"] for r in records])
        out_of_bounds = [r["name"] for r in records if not r["within_bounds"]]
        summary.update(
            clump_volume_error_mean=float(err.mean()),
            clump_volume_error_max_abs=float(np.abs(err).max()),
            clump_inertia_error_mean=float(ierr.mean()),
            clump_inertia_error_max=float(ierr.max()),
            clump_spheres_mean=float(np.mean([r["spheres"] for r in records])),
            clumps_out_of_bounds=float(len(out_of_bounds)),
        )
    return {
        "format": fmt,
        "frame": frame,
        "frame_definition": _frame_text(frame),
        "resolution": resolution,
        "units": avatars.units,
        "density_kg_m3": float(density),
        "source": avatars.source,
        "select": select or {},
        "settings": settings,
        "summary": summary,
        "clumps_out_of_bounds": out_of_bounds,
        "files": files,
        "avatars": records,
    }
