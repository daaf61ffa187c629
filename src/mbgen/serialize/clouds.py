"""Reading the ASCII PLY point clouds of the real stones until `mbgen.load_grains` lands on main.

Read with NumPy rather than trimesh because trimesh's PLY reader keeps vertices as float32, which
loses ~1e-7 relative precision on clouds that sit metres away from the origin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

__all__ = ["read_ply_cloud", "eesd_stones"]


def read_ply_cloud(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (N, 3) and normals (N, 3) or None of an ASCII PLY cloud; clear errors otherwise."""
    path = Path(path)
    with open(path, "rb") as fh:
        head = []
        for line in fh:
            head.append(line.decode("ascii", "replace").strip())
            if head[-1] == "end_header" or len(head) > 200:
                break
    if not head or head[0] != "ply" or "end_header" not in head:
        raise ValueError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    if not any(h.startswith("format ascii") for h in head):
        raise ValueError(f"{path}: only ASCII PLY clouds are read here (use trimesh for binary PLY)")
    props = [h.split()[-1] for h in head if h.startswith("property")]
    if not {"x", "y", "z"} <= set(props):
        raise ValueError(f"{path}: PLY vertices lack x, y, z properties")
    data = np.loadtxt(path, skiprows=len(head), ndmin=2)
    if data.shape[1] != len(props):
        raise ValueError(f"{path}: {data.shape[1]} columns but {len(props)} properties")
    pts = data[:, [props.index(a) for a in "xyz"]]
    nrm = data[:, [props.index(a) for a in ("nx", "ny", "nz")]] if {"nx", "ny", "nz"} <= set(props) else None
    return pts, nrm


def eesd_stones(folder, names=None):
    """Yield (name, points, normals, mesh or None) for the stones-eesd20 data set in `folder`."""
    folder = Path(folder)
    files = sorted(folder.glob("*.ply"), key=lambda p: int(p.stem) if p.stem.isdigit() else p.stem)
    for f in files:
        if names is not None and f.stem not in names:
            continue
        pts, nrm = read_ply_cloud(f)
        stl = folder / "meshes" / f"{f.stem}.stl"
        mesh = trimesh.load(stl, force="mesh") if stl.exists() else None
        yield f.stem, pts, nrm, mesh
