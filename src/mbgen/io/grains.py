"""Grains as surface points (and, when known, the closed solid): reading user files and the hand-over file.

`load_grains` reads a folder or a file of per-grain meshes (STL/OBJ/PLY/OFF), point clouds
(PLY/XYZ/NPY) or a labelled volume (TIFF/NPY/.mat, integers, 0 = background) and gives each
grain's surface points in physical units. It checks what it reads: a bad file is a ValueError
naming it (or, with ``on_error="skip"``, a warning and a line in the skipped list), and what
loads but looks wrong (re-wound faces, a binary mask or a greyscale scan given as labels, sizes
implausible for soil grains in the declared units) is a warning naming the file.
`GrainSet` is what the segment stage hands to serialize.
"""

from __future__ import annotations

import dataclasses
import os
import re
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from mbgen.io.files import read_npz, write_npz
from mbgen.io.options import LENGTH_UNITS, ON_ERROR, REPAIRS

__all__ = ["Grain", "GrainSet", "load_grains", "grains_from_labels", "read_mesh", "read_ascii_ply_cloud", "GRAINS_FORMAT",
           "LENGTH_UNITS", "ON_ERROR", "REPAIRS", "grain_size", "warn_implausible_sizes"]

GRAINS_FORMAT = "mbgen.grains"
GRAINS_FORMAT_VERSION = 1
MESH_EXT = {".stl", ".obj", ".off", ".glb", ".gltf"}
CLOUD_EXT = {".xyz", ".txt", ".csv"}
VOLUME_EXT = {".tif", ".tiff", ".mat"}
# .ply and .npy can hold either kind; their content decides
ALL_EXT = MESH_EXT | CLOUD_EXT | VOLUME_EXT | {".ply", ".npy"}
# sizes (equivalent diameter, m) outside this are not soil grains: a unit mix-up, the size check's hint
PLAUSIBLE_SIZE_M = (1e-6, 1.0)


class _RepairableMeshError(ValueError):
    """A mesh with open or extra pieces, which ``repair="largest_component"`` may fix."""


@dataclasses.dataclass
class Grain:
    """One grain.

    Parameters
    ----------
    name : str
    points : ndarray of shape (m, 3)
        Points on the grain's outer surface, physical units.
    normals : ndarray of shape (m, 3) or None
        Outward unit normals at `points`, when the source has them.
    mesh : trimesh.Trimesh or None
        The closed solid, when known (mesh inputs, labelled volumes, synthetic grains).
    units : str
    truth_note : str
        What was done to the true solid's file to make it one outward shell (`outer_shell`);
        "" when nothing was.
    """

    name: str
    points: np.ndarray
    normals: np.ndarray | None = None
    mesh: trimesh.Trimesh | None = None
    units: str = "m"
    truth_note: str = ""

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=np.float64)
        _check_points(self.points, self.name)
        if self.normals is not None:
            self.normals = np.asarray(self.normals, dtype=np.float64)
            if self.normals.shape != self.points.shape:
                raise ValueError(f"{self.name}: normals shape {self.normals.shape} != points shape {self.points.shape}")


def _check_points(points: np.ndarray, where: str) -> None:
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{where}: points must have shape (m, 3), got {points.shape}")
    if len(points) == 0:
        raise ValueError(f"{where}: no points (empty point cloud)")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{where}: {int((~np.isfinite(points)).any(axis=1).sum())} points have NaN or infinite coordinates")


def _check_mesh(mesh: trimesh.Trimesh, where: str) -> None:
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise ValueError(f"{where}: mesh has no faces")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError(f"{where}: mesh has NaN or infinite vertex coordinates")
    if not mesh.is_watertight:
        raise _RepairableMeshError(f"{where}: mesh is not closed (not watertight); a grain must be a closed surface")


@dataclasses.dataclass
class GrainSet:
    """Grains of one data set, with the file format that hands them from segment to serialize."""

    grains: list[Grain]
    source: str = ""
    units: str = "m"
    meta: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.grains)

    def __iter__(self):
        return iter(self.grains)

    def save(self, path: str | os.PathLike) -> Path:
        """Write all grains to one `.npz`, atomically (ragged arrays as concatenation + offsets)."""
        path = Path(path)
        if not self.grains:
            raise ValueError(f"{path}: refusing to write an empty grain set")
        g = self.grains
        pts = np.concatenate([x.points for x in g])
        p_off = np.cumsum([0] + [len(x.points) for x in g])
        has_n = np.array([x.normals is not None for x in g])
        nrm = np.concatenate([x.normals if x.normals is not None else np.zeros_like(x.points) for x in g])
        has_m = np.array([x.mesh is not None for x in g])
        verts = [x.mesh.vertices if x.mesh is not None else np.zeros((0, 3)) for x in g]
        faces = [x.mesh.faces if x.mesh is not None else np.zeros((0, 3), dtype=np.int64) for x in g]
        header = {
            "format": GRAINS_FORMAT,
            "version": GRAINS_FORMAT_VERSION,
            "source": self.source,
            "units": self.units,
            "meta": self.meta,
        }
        arrays = dict(
            names=np.array([x.name for x in g], dtype=str),
            points=pts,
            point_offsets=p_off,
            normals=nrm,
            has_normals=has_n,
            has_mesh=has_m,
            vertices=np.concatenate(verts),
            vertex_offsets=np.cumsum([0] + [len(v) for v in verts]),
            faces=np.concatenate(faces).astype(np.int64),
            face_offsets=np.cumsum([0] + [len(f) for f in faces]),
            truth_notes=np.array([x.truth_note for x in g], dtype=str),
        )
        return write_npz(path, arrays, header, compressed=True)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "GrainSet":
        path = Path(path)
        d, header = read_npz(path, GRAINS_FORMAT, GRAINS_FORMAT_VERSION, "grain")
        grains = []
        po, vo, fo = d["point_offsets"], d["vertex_offsets"], d["face_offsets"]
        for i, name in enumerate(d["names"]):
            mesh = None
            if d["has_mesh"][i]:
                mesh = trimesh.Trimesh(d["vertices"][vo[i] : vo[i + 1]], d["faces"][fo[i] : fo[i + 1]], process=False)
            grains.append(
                Grain(
                    name=str(name),
                    points=d["points"][po[i] : po[i + 1]],
                    normals=d["normals"][po[i] : po[i + 1]] if d["has_normals"][i] else None,
                    mesh=mesh,
                    units=header.get("units", "m"),
                    truth_note=str(d["truth_notes"][i]) if "truth_notes" in d else "",
                )
            )
        return cls(grains=grains, source=header.get("source", ""), units=header.get("units", "m"), meta=header.get("meta", {}))


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def load_grains(
    path: str | os.PathLike,
    *,
    voxel_size: float = 1.0,
    units: str = "m",
    scale: float = 1.0,
    max_points: int = 20000,
    min_voxels: int = 100,
    seed: int = 0,
    truth_meshes: str | os.PathLike | None = None,
    on_error: str = "fail",
    repair: str = "none",
    skipped: list | None = None,
) -> list[Grain]:
    """Read grains from a file or a folder of files.

    Parameters
    ----------
    path : path
        A mesh (STL/OBJ/OFF/PLY with faces: one grain, must be closed), a point cloud
        (PLY without faces, XYZ/TXT/CSV with x y z [nx ny nz] columns, NPY of shape (m, 3) or
        (m, 6): one grain), a labelled volume (TIFF, NPY or .mat of integers, 0 = background:
        one grain per label), or a folder of such files (sorted naturally: 1, 2, ..., 10).
    voxel_size : float
        Edge length of a voxel (labelled volumes only), in the file's unit: times `scale` it
        is in `units`.
    units : str
        The length unit of the result, one of `LENGTH_UNITS`. Grains whose size is implausible
        for soil grains in it (1 µm to 1 m) are named in a warning.
    scale : float
        Multiplies every length read (mesh / cloud coordinates and `voxel_size`) to give
        `units`, e.g. 1e6 to read metres as µm.
    max_points : int
        Surface points kept per grain (even sampling of meshes; clouds larger than this are
        subsampled at random).
    min_voxels : int
        Labels with fewer voxels are dropped (labelled volumes only).
    seed : int
        For the subsampling.
    truth_meshes : path or None
        A folder of closed meshes (STL/OBJ/PLY/OFF) named like the grains (``9.stl`` for
        ``9.ply``), scaled by `scale`: each becomes its grain's true solid (`Grain.mesh`, used for
        the fit IoU). Grains without a mesh there keep none.
    on_error : {"fail", "skip"}
        A file that cannot be read as a grain (an open mesh, an unreadable or malformed file):
        raise a ValueError naming it ("fail"), or leave it out with a warning naming it and go
        on ("skip"; a bad truth mesh leaves its grain without one). An error either way when
        no grain is left.
    repair : {"none", "largest_component"}
        "largest_component": a mesh with open pieces or a second solid beside the grain keeps
        its largest closed piece (and the cavities inside it); a warning names the file and
        what was dropped.
    skipped : list, optional
        With ``on_error="skip"``, one ``(file, reason)`` pair per file left out is appended here.

    Returns
    -------
    list of Grain
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    if scale <= 0 or voxel_size <= 0:
        raise ValueError(f"{path}: scale ({scale}) and voxel_size ({voxel_size}) must be > 0")
    if units not in LENGTH_UNITS:
        raise ValueError(f"{path}: unknown length unit {units!r}; use one of {', '.join(LENGTH_UNITS)}")
    if on_error not in ON_ERROR or repair not in REPAIRS:
        raise ValueError(f"{path}: on_error must be one of {ON_ERROR} and repair one of {REPAIRS}; "
                         f"got {on_error!r}, {repair!r}")
    skipped = [] if skipped is None else skipped
    rng = np.random.default_rng(seed)
    if path.is_dir():
        files = sorted((p for p in path.iterdir() if p.is_file() and p.suffix.lower() in ALL_EXT), key=_natural_key)
        if not files:
            raise ValueError(f"{path}: folder holds no grain files ({', '.join(sorted(ALL_EXT))})")
    elif path.suffix.lower() not in ALL_EXT:
        raise ValueError(f"{path}: unknown grain file type '{path.suffix}' (known: {', '.join(sorted(ALL_EXT))})")
    else:
        files = [path]
    out, file_of = [], {}
    first_skip = len(skipped)
    for f in files:
        try:
            got = _load_one(f, voxel_size * scale, units, scale, max_points, min_voxels, rng, repair)
        except ValueError as exc:
            _skip_or_raise(exc, f, on_error, skipped, several=len(files) > 1)
            continue
        out += got
        file_of.update((g.name, f.name) for g in got)
    if not out:
        raise ValueError(f"{path}: no grain is left: all {len(files)} files were skipped "
                         f"(first: {skipped[first_skip][0]}: {skipped[first_skip][1]})")
    if truth_meshes is not None:
        _attach_truth(out, Path(truth_meshes), scale, on_error, repair, skipped)
    warn_implausible_sizes(out, units, where=str(path), files=file_of)
    return out


def _skip_or_raise(exc: ValueError, path: Path, on_error: str, skipped: list, *, several: bool) -> None:
    """With on_error "skip", note the file and warn; otherwise raise `exc` with what to do about it."""
    message = str(exc)
    if on_error == "skip":
        reason = message[len(str(path)) + 2:] if message.startswith(f"{path}: ") else message
        skipped.append((str(path), reason))
        warnings.warn(f"{path}: skipped (data.on_error=skip): {reason}", stacklevel=3)
        return
    fixes = ["data.on_error=skip leaves this file out and reads the rest"] if several else []
    if isinstance(exc, _RepairableMeshError):
        fixes.append("data.repair=largest_component keeps the mesh's largest closed piece")
    if not fixes:
        raise exc
    raise ValueError(f"{message}; {', or '.join(fixes)}") from exc


def _attach_truth(grains: list[Grain], folder: Path, scale: float, on_error: str = "fail", repair: str = "none",
                  skipped: list | None = None) -> None:
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: truth_meshes folder does not exist")
    by_name = {g.name: g for g in grains}
    files = [p for p in sorted(folder.iterdir()) if p.stem in by_name and p.suffix.lower() in (".stl", ".obj", ".ply", ".off")]
    for path in files:
        grain = by_name[path.stem]
        try:
            grain.mesh, grain.truth_note = outer_shell(read_mesh(path, scale=scale, repair=repair), where=str(path))
        except ValueError as exc:
            _skip_or_raise(exc, path, on_error, [] if skipped is None else skipped, several=len(files) > 1)


def grain_size(grain: Grain) -> float:
    """A grain's size in its units: the equivalent diameter (6V/π)^(1/3) of its solid when known,
    else the longest side of its points' bounding box."""
    if grain.mesh is not None:
        return float((6.0 * abs(grain.mesh.volume) / np.pi) ** (1.0 / 3.0))
    return float(np.ptp(grain.points, axis=0).max())


def warn_implausible_sizes(grains: Sequence[Grain], units: str, *, where: str = "grains",
                           files: dict[str, str] | None = None) -> list[str]:
    """Warn, naming them, about grains whose size is not a soil grain's in `units` (1 µm to 1 m).

    A size out of this range is nearly always a unit mix-up (a file in metres read as mm gives
    0.2 mm "stones"); the warning says how to fix it. Grains in "voxel" units are not checked.

    Parameters
    ----------
    files : dict, optional
        The file each grain was read from, by grain name, for the message.

    Returns
    -------
    list of str
        The names of the grains warned about.
    """
    per_metre = LENGTH_UNITS.get(units)
    if per_metre is None or not grains:
        return []
    lo, hi = (v / per_metre for v in PLAUSIBLE_SIZE_M)
    bad = [(g.name, size) for g in grains if not lo <= (size := grain_size(g)) <= hi]
    if bad:
        files = files or {}
        shown = ", ".join(f"{files.get(n, n)} ({s:.3g} {units})" for n, s in bad[:5]) + (" ..." if len(bad) > 5 else "")
        warnings.warn(
            f"{where}: {len(bad)} of {len(grains)} grains have a size implausible for soil grains in "
            f"data.units={units} (expected {lo:g} to {hi:g} {units}, i.e. 1 µm to 1 m): {shown}. If the files "
            f"are in another unit, set data.units to it or convert with data.scale (e.g. data.scale=1000 "
            f"reads metres as mm)", stacklevel=2)
    return [n for n, _ in bad]


def outer_shell(mesh: trimesh.Trimesh, *, where: str = "mesh") -> tuple[trimesh.Trimesh, str]:
    """The outer closed shell of a grain's mesh, wound outward, and a note of what was changed.

    A scanned solid's mesh may hold closed inner shells (cavities no surface scan sees) and may be
    wound inside-out; the grain's true solid, the one its surface scan can be compared with, is
    the outer shell alone, with a positive volume. Inner shells are the connected bodies that lie
    inside the largest one; a body outside it is a second solid and a clear error.

    Returns
    -------
    (trimesh.Trimesh, str)
        The outer shell and a note ("" when the mesh was already one outward shell), e.g.
        "outer shell kept, 3 inner shells (cavities, 4.1 % of its volume) dropped; re-wound outward".
    """
    bodies = mesh.split(only_watertight=False)
    notes = []
    if len(bodies) > 1:
        bodies = sorted(bodies, key=lambda b: -abs(b.volume))
        outer, inner = bodies[0], bodies[1:]
        probe = np.array([b.vertices[0] for b in inner])
        inside = np.asarray(outer.contains(probe), dtype=bool)
        if not np.all(inside):
            raise _RepairableMeshError(f"{where}: holds {int(np.sum(~inside)) + 1} separate solids; one grain per file")
        share = sum(abs(b.volume) for b in inner) / abs(outer.volume)
        notes.append(f"outer shell kept, {len(inner)} inner shell{'s' * (len(inner) > 1)} "
                     f"(cavities, {100 * share:.1f} % of its volume) dropped")
        mesh = outer
    if mesh.volume < 0:
        mesh = mesh.copy()
        mesh.invert()
        notes.append("re-wound outward (the file's faces point inward)")
        warnings.warn(f"{where}: the mesh's faces point inward (inverted normals); re-wound outward", stacklevel=2)
    return mesh, "; ".join(notes)


def _load_one(path: Path, voxel_size, units, scale, max_points, min_voxels, rng, repair="none") -> list[Grain]:
    from mbgen.io.volumes import check_numeric, check_volume, read_npy, read_volume

    ext = path.suffix.lower()
    if ext in VOLUME_EXT:
        labels = _as_labels(read_volume(path, mmap=False), path, min_voxels)
        return grains_from_labels(labels, voxel_size, units=units, min_voxels=min_voxels, prefix=path.stem, where=str(path))
    if ext == ".npy":
        arr = check_numeric(read_npy(path), str(path))
        if arr.ndim == 3:
            labels = _as_labels(check_volume(arr, str(path)), path, min_voxels)
            return grains_from_labels(labels, voxel_size, units=units, min_voxels=min_voxels, prefix=path.stem, where=str(path))
        if arr.ndim == 2 and arr.shape[1] in (3, 6):
            return [_cloud(path, arr[:, :3] * scale, arr[:, 3:] if arr.shape[1] == 6 else None, units, max_points, rng)]
        raise ValueError(f"{path}: .npy must be a point cloud (m, 3)/(m, 6) or a labelled volume (3-D); got shape {arr.shape}")
    if ext in CLOUD_EXT:
        try:
            arr = np.loadtxt(path, delimiter="," if ext == ".csv" else None, ndmin=2)
        except ValueError as exc:
            raise ValueError(f"{path}: cannot read x y z columns ({exc})") from exc
        if arr.size == 0:
            raise ValueError(f"{path}: no points (empty point cloud)")
        if arr.shape[1] not in (3, 6):
            raise ValueError(f"{path}: need 3 (x y z) or 6 (x y z nx ny nz) columns, got {arr.shape[1]}")
        return [_cloud(path, arr[:, :3] * scale, arr[:, 3:] if arr.shape[1] == 6 else None, units, max_points, rng)]
    if ext == ".ply":
        cloud = read_ascii_ply_cloud(path)
        if cloud is not None:
            return [_cloud(path, cloud[0] * scale, cloud[1], units, max_points, rng)]
    # meshes, and PLY files trimesh reads (binary, or with faces)
    obj = _read_geometry(path)
    if isinstance(obj, trimesh.Trimesh) and len(obj.faces):
        mesh, note = outer_shell(read_mesh(path, scale=scale, obj=obj, repair=repair), where=str(path))
        pts, fidx = trimesh.sample.sample_surface_even(mesh, max_points, seed=int(rng.integers(2**31)))
        return [Grain(name=path.stem, points=pts, normals=mesh.face_normals[fidx], mesh=mesh, units=units, truth_note=note)]
    verts = np.asarray(getattr(obj, "vertices", np.zeros((0, 3))), dtype=np.float64)
    normals = _ply_normals(obj) if ext == ".ply" else None
    return [_cloud(path, verts * scale, normals, units, max_points, rng)]


def read_ascii_ply_cloud(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None] | None:
    """Points and normals, float64, of an ASCII PLY point cloud; None for any other PLY.

    trimesh reads PLY 'float' properties as float32, which rounds the eesd stones' coordinates
    (metres, a few metres from the origin, written with 15 digits) to ~2e-7 m. This reader keeps
    the file's digits. Binary PLY and PLY with faces return None: trimesh reads those (a binary
    float is float32 in the file already).

    Returns
    -------
    (points (N, 3), normals (N, 3) or None) or None
    """
    path = Path(path)
    head = []
    with open(path, "rb") as fh:
        for raw in fh:
            head.append(raw.decode("latin-1").strip())
            if head[-1] == "end_header" or len(head) > 1000:
                break
    if not head or head[0] != "ply" or head[-1] != "end_header":
        raise ValueError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    if not any(h.startswith("format ascii") for h in head):
        return None
    elements: list[tuple[str, int, list[str]]] = []
    for h in head:
        t = h.split()
        if len(t) >= 3 and t[0] == "element":
            try:
                elements.append((t[1], int(t[2]), []))
            except ValueError:
                raise ValueError(f"{path}: bad PLY element line '{h}'") from None
        elif len(t) >= 3 and t[0] == "property" and elements:
            elements[-1][2].append(t[-1])
    if not elements or elements[0][0] != "vertex" or any(count > 0 for _, count, _ in elements[1:]):
        return None  # a mesh (faces), or a layout trimesh knows better
    _, count, props = elements[0]
    if not {"x", "y", "z"} <= set(props):
        raise ValueError(f"{path}: PLY vertices lack x, y, z properties (have {props})")
    if count == 0:
        raise ValueError(f"{path}: no points (empty point cloud)")
    try:
        data = np.loadtxt(path, skiprows=len(head), max_rows=count, ndmin=2, dtype=np.float64, encoding="latin-1")
    except ValueError as exc:
        raise ValueError(f"{path}: unreadable ASCII PLY vertex rows ({exc})") from exc
    if data.shape != (count, len(props)):
        raise ValueError(f"{path}: truncated or malformed PLY: the header gives {count} vertices of {len(props)} "
                         f"properties, the file holds {data.shape[0]} rows of {data.shape[1] if data.ndim == 2 else 0}")
    pts = data[:, [props.index(a) for a in "xyz"]]
    has_n = {"nx", "ny", "nz"} <= set(props)
    return pts, (data[:, [props.index(a) for a in ("nx", "ny", "nz")]] if has_n else None)


def _read_geometry(path: Path):
    try:
        obj = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises many types for truncated / corrupt files
        raise ValueError(f"{path}: unreadable or truncated file ({type(exc).__name__}: {exc})") from exc
    if isinstance(obj, trimesh.Scene):
        geoms = list(obj.geometry.values())
        if len(geoms) != 1:
            raise ValueError(f"{path}: holds {len(geoms)} geometries; one grain per file")
        obj = geoms[0]
    return obj


def read_mesh(path: str | os.PathLike, *, scale: float = 1.0, obj=None, repair: str = "none") -> trimesh.Trimesh:
    """A closed, consistently wound triangle mesh from a file, scaled; ValueError naming the file if it is not one.

    Faces wound against their neighbours are re-wound (trimesh.repair.fix_winding) with a
    warning; ``repair="largest_component"`` keeps the largest closed piece (see `load_grains`).
    """
    path = Path(path)
    obj = _read_geometry(path) if obj is None else obj
    if not isinstance(obj, trimesh.Trimesh) or not len(obj.faces):
        raise ValueError(f"{path}: not a triangle mesh (no faces)")
    mesh = obj.copy()
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError(f"{path}: mesh has NaN or infinite vertex coordinates")
    mesh.merge_vertices()
    mesh.apply_scale(scale)
    if repair == "largest_component":
        mesh = _largest_closed_piece(mesh, str(path))
    _check_mesh(mesh, str(path))
    if not mesh.is_winding_consistent:
        before = mesh.faces.copy()
        trimesh.repair.fix_winding(mesh)
        flipped = np.any(mesh.faces != before, axis=1)
        if mesh.volume < 0:  # fix_winding follows the first face; the wrong ones were the others
            mesh.invert()
            flipped = ~flipped
        warnings.warn(f"{path}: {int(flipped.sum())} of {len(before)} faces were wound against their neighbours "
                      f"(inverted normals); re-wound outward", stacklevel=3)
    return mesh


def _largest_closed_piece(mesh: trimesh.Trimesh, where: str) -> trimesh.Trimesh:
    """The mesh's largest closed piece and the closed pieces inside it (cavities, for `outer_shell`); warns what went."""
    if mesh.is_watertight and mesh.body_count == 1:
        return mesh
    pieces = mesh.split(only_watertight=False)
    closed = sorted((p for p in pieces if p.is_watertight), key=lambda p: -abs(p.volume))
    if not closed:
        raise ValueError(f"{where}: no closed piece to keep ({len(pieces)} open piece{'s' * (len(pieces) > 1)}, "
                         f"{len(mesh.faces)} faces); data.repair=largest_component drops extra pieces but does not "
                         f"fill holes")
    keep, rest = closed[0], [p for p in pieces if p is not closed[0]]
    inner = [p for p in rest if p.is_watertight and bool(keep.contains(p.vertices[:1])[0])]
    dropped = [p for p in rest if not any(p is q for q in inner)]
    if not dropped:
        return mesh
    n_open = sum(not p.is_watertight for p in dropped)
    n_closed = len(dropped) - n_open
    what = []
    if n_open:
        what.append(f"{n_open} open piece{'s' * (n_open > 1)} ({sum(len(p.faces) for p in dropped if not p.is_watertight)} faces)")
    if n_closed:
        share = sum(abs(p.volume) for p in dropped if p.is_watertight) / abs(keep.volume)
        what.append(f"{n_closed} separate closed solid{'s' * (n_closed > 1)} ({100 * share:.1f} % of the kept volume)")
    warnings.warn(f"{where}: data.repair=largest_component kept the largest closed piece ({len(keep.faces)} faces) "
                  f"and dropped {' and '.join(what)}", stacklevel=4)
    return trimesh.util.concatenate([keep, *inner]) if inner else keep


def _ply_normals(obj) -> np.ndarray | None:
    raw = getattr(obj, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
    if isinstance(raw, dict) and all(k in raw for k in ("nx", "ny", "nz")):
        return np.stack([np.asarray(raw[k], dtype=np.float64).ravel() for k in ("nx", "ny", "nz")], axis=1)
    return None


def _cloud(path: Path, pts, normals, units, max_points, rng) -> Grain:
    pts = np.asarray(pts, dtype=np.float64)
    _check_points(pts, str(path))
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != pts.shape or not np.all(np.isfinite(normals)):
            raise ValueError(f"{path}: normals are malformed (shape {normals.shape} or non-finite)")
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = normals / np.where(length > 0, length, 1.0)
    if len(pts) > max_points:
        keep = np.sort(rng.choice(len(pts), max_points, replace=False))
        pts = pts[keep]
        normals = normals[keep] if normals is not None else None
    return Grain(name=path.stem, points=pts, normals=normals, mesh=None, units=units)


def _as_labels(vol: np.ndarray, path: Path, min_voxels: int = 100) -> np.ndarray:
    """`vol` as integer labels, checked: errors for what cannot be labels, warnings for what looks like a mix-up."""
    if vol.dtype.kind == "b":
        vol = vol.astype(np.uint8)
    elif vol.dtype.kind == "f":
        if not (np.all(np.isfinite(vol)) and np.all(vol == np.round(vol))):
            raise ValueError(f"{path}: a labelled volume must hold integers (0 = background), got {vol.dtype} values "
                             f"that are not whole numbers; greyscale scans go through the segment stage (data.source=volume)")
        stored, vol = vol.dtype, vol.astype(np.int64)
        warnings.warn(f"{path}: the labelled volume is stored as {stored} floats, read as integer labels; a label "
                      f"volume is normally an integer type, and a float one may be a greyscale scan or a probability "
                      f"map (segment those with data.source=volume)", stacklevel=3)
    if vol.min() < 0:
        raise ValueError(f"{path}: labels must be >= 0")
    top = vol.max()
    if top == 0:
        raise ValueError(f"{path}: labelled volume has no grains (all zero): no solid voxel")
    background = int(np.count_nonzero(vol == 0))
    if background == 0:
        raise ValueError(f"{path}: labelled volume has no background (no voxel is 0): all solid. Labels need 0 = "
                         f"background; a greyscale scan goes through the segment stage (data.source=volume)")
    solid = vol.size - background
    if np.count_nonzero(vol == top) == solid:
        if solid >= 0.05 * vol.size:
            warnings.warn(f"{path}: the labelled volume holds only 0 and {top}: it looks like a binary mask (one huge "
                          f"label for all the solid), not one label per grain; to split it into grains, read it with "
                          f"data.source=volume", stacklevel=3)
        return vol
    why = _greyscale_signs(vol, solid, min_voxels)
    if why:
        warnings.warn(f"{path}: the labelled volume looks like a greyscale scan, not one label per grain: {why}; "
                      f"to segment a scan use data.source=volume", stacklevel=3)
    return vol


def _greyscale_signs(vol: np.ndarray, solid: int, min_voxels: int) -> str:
    """Why `vol` looks like grey values rather than labels ("" when it does not).

    A label volume is made of solid blocks of one value, few labels for its size; grey values
    are noisy, so neighbouring voxels seldom share one, and a scan has far more distinct values
    than grains of `min_voxels` voxels could fill.
    """
    signs = []
    top = int(vol.max())
    # bincount is linear in the voxels (and grains_from_labels makes it anyway); unique sorts
    n_labels = int(np.count_nonzero(np.bincount(vol.ravel().astype(np.intp, copy=False))[1:])) if top < 2**26 else int(np.unique(vol).size) - 1
    if n_labels * max(min_voxels, 1) > solid:
        signs.append(f"{n_labels} distinct labels in {solid} solid voxels, more than grains of "
                     f"data.min_voxels={min_voxels} voxels could fill")
    # a central block of at most 64³ is enough to see the texture, at little cost for a 1024³ scan
    block = vol[tuple(slice(max(0, (n - 64) // 2), max(0, (n - 64) // 2) + 64) for n in vol.shape)]
    same = pairs = 0
    for axis in range(3):
        a = np.moveaxis(block, axis, 0)
        both = (a[1:] != 0) & (a[:-1] != 0)
        pairs += int(both.sum())
        same += int((both & (a[1:] == a[:-1])).sum())
    if pairs >= 1000 and same < 0.5 * pairs:
        signs.append(f"only {100 * same / pairs:.1f} % of neighbouring solid voxels share a label")
    return "; ".join(signs)


def grains_from_labels(
    labels: np.ndarray,
    voxel_size: float,
    *,
    units: str = "m",
    min_voxels: int = 100,
    prefix: str = "grain",
    where: str | None = None,
    origin: Sequence[float] = (0.0, 0.0, 0.0),
) -> list[Grain]:
    """One grain per label: the closed marching-cubes surface of its mask, in physical units.

    Parameters
    ----------
    labels : ndarray of int, shape (planes, rows, columns)
        0 = background.
    voxel_size : float
        Voxel edge in `units`.
    min_voxels : int
        Labels with fewer voxels are skipped (too small to describe a shape).
    prefix : str
        Grains are named ``{prefix}_{label:05d}``.
    where : str, optional
        The file the labels came from, for error messages (default: `prefix`).
    origin : (3,) float
        Physical position of voxel (0, 0, 0).
    """
    from scipy import ndimage

    from mbgen.metaball import grid_mesh  # here, not at the top: the config checks import this module's constants

    labels = np.asarray(labels)
    counts = np.bincount(labels.ravel())
    slices = ndimage.find_objects(labels)
    grains = []
    for lab, sl in enumerate(slices, start=1):
        if sl is None or counts[lab] < min_voxels:
            continue
        mask = np.pad(labels[sl] == lab, 1)
        corner = np.array([s.start - 1 for s in sl], dtype=np.float64) * voxel_size + np.asarray(origin, dtype=np.float64)
        mesh = grid_mesh(mask.astype(np.float32), corner, voxel_size, level=0.5)
        grains.append(
            Grain(name=f"{prefix}_{lab:05d}", points=mesh.vertices.copy(), normals=mesh.vertex_normals.copy(), mesh=mesh, units=units)
        )
    if not grains:
        raise ValueError(f"{where or prefix}: no label has at least {min_voxels} voxels")
    return grains
