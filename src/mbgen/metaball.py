"""The metaball descriptor: field, gradient, inside test, surface mesh, and the avatar file format.

A metaball with n control points has weights k_i > 0 and centres x_i in R^3; its field is

    f(x) = sum_i k_i / |x - x_i|^2

and the solid is {x : f(x) >= 1} (SPEC §2, paper Eq. 7). A single control point is a sphere of
radius sqrt(k).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import trimesh
from skimage import measure

from mbgen.grid import metaball_grid, occupied_box, radius_field_on_grid
from mbgen.io.files import atomic_write, json_default, read_npz, write_npz

__all__ = [
    "AVATAR_FORMAT",
    "AVATAR_FORMAT_VERSION",
    "AvatarSet",
    "Metaball",
    "field",
    "field_gradient",
    "grid_mesh",
    "mesh_metaball",
]

AVATAR_FORMAT = "mbgen.avatars"
AVATAR_FORMAT_VERSION = 1


@jax.jit
def field(k, centers, points):
    """Metaball field f at points, vectorised over any leading batch axes.

    Parameters
    ----------
    k : array of shape (..., n)
        Control-point weights (length² units).
    centers : array of shape (..., n, 3)
        Control-point positions.
    points : array of shape (..., m, 3)
        Where to evaluate; leading axes broadcast against those of `k`.

    Returns
    -------
    f : array of shape (..., m)

    References
    ----------
    Paper Eq. 7 and Eq. 10 (the inner sum).
    """
    d = points[..., :, None, :] - centers[..., None, :, :]
    r2 = jnp.sum(d * d, axis=-1)
    # A point exactly on a control point has infinite field; clamping keeps gradients finite.
    r2 = jnp.maximum(r2, jnp.finfo(r2.dtype).tiny)
    return jnp.sum(k[..., None, :] / r2, axis=-1)


@jax.jit
def field_gradient(k, centers, points):
    """Gradient of the field with respect to the points, shape (..., m, 3).

    ∇f(x) = -2 Σ_i k_i (x - x_i) / |x - x_i|^4.
    """
    d = points[..., :, None, :] - centers[..., None, :, :]
    r2 = jnp.maximum(jnp.sum(d * d, axis=-1), jnp.finfo(d.dtype).tiny)
    w = -2.0 * k[..., None, :] / (r2 * r2)
    return jnp.sum(w[..., None] * d, axis=-2)


@jax.jit
def _radius_field(k, centers, points):
    """f^(-1/2): equals 1 on the surface and is exactly |x - c|/sqrt(k) for one control point.

    Marching cubes interpolates linearly between grid nodes; f itself falls off as 1/r², so its
    linear interpolation biases the surface inwards. f^(-1/2) is linear in r for a sphere and close
    to linear near the surface of any metaball, which is what keeps volumes within 1 % at modest
    resolutions.
    """
    return jax.lax.rsqrt(field(k, centers, points))


def mesh_metaball(k, centers, *, resolution: int = 64, coarse: int = 24) -> trimesh.Trimesh:
    """Triangle mesh of the f = 1 surface by marching cubes on an adaptive bounding box.

    The box is found in two passes: any point of the solid lies within sqrt(Σk) of some control
    point, which bounds a coarse grid; the coarse grid's occupied cells (plus one cell) bound the
    fine grid of `resolution` cells along the longest side.

    Parameters
    ----------
    k : ndarray of shape (n,)
    centers : ndarray of shape (n, 3)
    resolution : int
        Grid cells along the longest side of the solid's bounding box.
    coarse : int
        Cells along the longest side of the first, bounding pass.

    Returns
    -------
    trimesh.Trimesh
        Closed, outward-oriented surface in the units of `centers`.
    """
    return grid_mesh(*metaball_grid(k, centers, resolution=resolution, coarse=coarse))


def grid_mesh(values, origin, spacing: float, level: float = 1.0) -> trimesh.Trimesh:
    """Closed, outward-oriented marching-cubes mesh of a field grid where inside is below `level`.

    Parameters
    ----------
    values : ndarray of shape (a, b, c)
        E.g. f^(-1/2) on a regular grid.
    origin : (3,) float
        Position of node (0, 0, 0).
    spacing : float
        Grid spacing (isotropic).
    """
    verts, faces, _, _ = measure.marching_cubes(values, level=level)
    # build (and merge vertices) in grid units: trimesh's merge tolerance is absolute (1e-8), which
    # would weld distinct vertices of a micrometre grain given in metres
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=True)
    mesh.apply_scale(float(spacing))
    mesh.apply_translation(np.asarray(origin, dtype=np.float64))
    if mesh.volume < 0:
        mesh.invert()
    return mesh


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Metaball:
    """A metaball avatar in physical units.

    Parameters
    ----------
    k : ndarray of shape (n,)
        Weights (length² units); k = 0 switches a control point off.
    centers : ndarray of shape (n, 3)
        Control-point positions.

    Notes
    -----
    Registered as a JAX pytree, so a `Metaball` (or a batch of them, with leading axes on both
    arrays) can be passed straight into jitted functions.
    """

    k: Any
    centers: Any

    def __post_init__(self):
        k, c = np.shape(self.k), np.shape(self.centers)
        if len(c) < 2 or c[-1] != 3 or c[:-1] != k:
            raise ValueError(f"Metaball: k has shape {k} and centers {c}; need (..., n) and (..., n, 3)")

    @property
    def n(self) -> int:
        return int(np.shape(self.k)[-1])

    def field(self, points):
        """Field f at `points` (ndarray of shape (..., m, 3)); returns shape (..., m)."""
        return field(jnp.asarray(self.k), jnp.asarray(self.centers), jnp.asarray(points))

    def gradient(self, points):
        """∇f at `points`; returns shape (..., m, 3)."""
        return field_gradient(jnp.asarray(self.k), jnp.asarray(self.centers), jnp.asarray(points))

    def contains(self, points) -> np.ndarray:
        """Boolean inside test f(x) >= 1, shape (..., m)."""
        return np.asarray(self.field(points) >= 1.0)

    def mesh(self, resolution: int = 64) -> trimesh.Trimesh:
        """Mesh of the f = 1 surface (see `mesh_metaball`)."""
        return mesh_metaball(np.asarray(self.k), np.asarray(self.centers), resolution=resolution)

    def volume(self, resolution: int = 64) -> float:
        """Volume of the solid, from its mesh at `resolution`."""
        return float(self.mesh(resolution).volume)

    def area(self, resolution: int = 64) -> float:
        """Surface area, from its mesh at `resolution`."""
        return float(self.mesh(resolution).area)

    def to_vector(self) -> np.ndarray:
        """Flatten to the VAE input layout: (n, 4) rows of (k, x, y, z), raveled to (4n,)."""
        k = np.asarray(self.k)[..., None]
        return np.concatenate([k, np.asarray(self.centers)], axis=-1).reshape(*k.shape[:-2], -1)

    @classmethod
    def from_vector(cls, v) -> "Metaball":
        """Inverse of `to_vector`."""
        v = np.asarray(v)
        if v.shape[-1] % 4:
            raise ValueError(f"descriptor length {v.shape[-1]} is not a multiple of 4")
        v = v.reshape(*v.shape[:-1], -1, 4)
        return cls(k=v[..., 0], centers=v[..., 1:])


def reach(k) -> np.ndarray:
    """R = sqrt(Σ_i k_i) over the last axis: the radius of one sphere of the same total weight.

    Every point of the solid lies within R of some control point, and scaling an avatar by a
    (centres × a, k × a²) scales R by a, so R is a size of the avatar. k < 0 counts as 0; an
    avatar of no weight gets R = 1 (so that dividing by R is safe).
    """
    r = np.sqrt(np.clip(np.asarray(k, dtype=np.float64), 0.0, None).sum(axis=-1))
    return np.where(r > 0, r, 1.0)


def scale_avatars(desc, factor) -> np.ndarray:
    """Descriptors (..., n, 4) of avatars scaled by factor ((...) or a scalar): centres × factor, k × factor².

    The solid of the result is the original solid scaled by factor about the origin.
    """
    desc = np.array(desc, copy=True)
    f = np.broadcast_to(np.asarray(factor, dtype=desc.dtype), desc.shape[:-2])[..., None]
    desc[..., 0] *= f**2
    desc[..., 1:] *= f[..., None]
    return desc


# the four proper rotations that keep a set of principal axes (up to their signs): the frames
# `centers_in_principal_frame` cannot tell apart
PRINCIPAL_FLIPS = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)


def control_point_spread(k, centers) -> tuple[np.ndarray, np.ndarray]:
    """Control points about their weighted centroid and their weighted covariance.

    The weights are k^(3/2), normalised per avatar (sqrt(k) is a control sphere's radius, k^(3/2)
    its volume; k <= 0 weighs nothing).

    Parameters
    ----------
    k : ndarray of shape (N, n)
    centers : ndarray of shape (N, n, 3)

    Returns
    -------
    offsets : ndarray of shape (N, n, 3)
        Centres minus each avatar's weighted centroid.
    cov : ndarray of shape (N, 3, 3)
    """
    k = np.asarray(k, dtype=np.float64)
    x = np.asarray(centers, dtype=np.float64)
    w = np.clip(k, 0.0, None) ** 1.5
    w = w / np.maximum(w.sum(axis=1, keepdims=True), np.finfo(float).tiny)
    d = x - np.einsum("ni,nij->nj", w, x)[:, None, :]
    return d, np.einsum("ni,nij,nik->njk", w, d, d)


def centers_in_principal_frame(k, centers) -> np.ndarray:
    """Control points of each avatar in its own principal frame, shape (N, n, 3).

    Centred on the weighted centroid and rotated, by a proper rotation, onto the weighted
    principal axes (`control_point_spread`), largest spread first. The axes' signs are left as
    the eigensolver gives them.

    Parameters
    ----------
    k : ndarray of shape (N, n)
    centers : ndarray of shape (N, n, 3)
    """
    d, cov = control_point_spread(k, centers)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues; columns are axes
    axes = vecs[..., ::-1]
    axes[..., 2] *= np.sign(np.linalg.det(axes))[:, None]
    return np.einsum("nij,njk->nik", d, axes)


@dataclasses.dataclass
class AvatarSet:
    """A set of N metaball avatars with n control points each: one file per data set.

    Parameters
    ----------
    k : ndarray of shape (N, n)
    centers : ndarray of shape (N, n, 3)
        In each grain's centred frame (scan coordinates = centers * scale + translation).
    names : sequence of N str
    translation : ndarray of shape (N, 3)
        Where each grain's centroid sat in scan coordinates.
    scale : ndarray of shape (N,)
        Scale applied before fitting (1 when none).
    units : str
        Length unit of `centers`, `translation` (e.g. "m", "um").
    source : str
        Where the grains came from.
    metrics : dict of str -> ndarray of shape (N,)
        Per-avatar fit report (RMS, IoU, ...).
    meta : dict
        Anything JSON-serialisable (config, versions).
    """

    k: np.ndarray
    centers: np.ndarray
    names: Sequence[str] = ()
    translation: np.ndarray | None = None
    scale: np.ndarray | None = None
    units: str = "m"
    source: str = ""
    metrics: dict = dataclasses.field(default_factory=dict)
    meta: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        self.k = np.asarray(self.k)
        self.centers = np.asarray(self.centers)
        N = len(self.k)
        if not self.names:
            self.names = [f"avatar_{i:05d}" for i in range(N)]
        self.names = [str(x) for x in self.names]
        if self.translation is None:
            self.translation = np.zeros((N, 3), dtype=self.centers.dtype)
        if self.scale is None:
            self.scale = np.ones(N, dtype=self.centers.dtype)
        self.translation = np.asarray(self.translation)
        self.scale = np.asarray(self.scale)
        self.metrics = {str(a): np.asarray(b) for a, b in self.metrics.items()}
        self.validate()

    def validate(self, where: str = "AvatarSet") -> None:
        """Raise ValueError naming `where` for NaN, negative k, or inconsistent shapes."""
        k, c = self.k, self.centers
        if k.ndim != 2:
            raise ValueError(f"{where}: k must have shape (N, n), got {k.shape}")
        N, n = k.shape
        if c.shape != (N, n, 3):
            raise ValueError(f"{where}: centers must have shape ({N}, {n}, 3), got {c.shape}")
        if len(self.names) != N:
            raise ValueError(f"{where}: {len(self.names)} names for {N} avatars")
        if self.translation.shape != (N, 3) or self.scale.shape != (N,):
            raise ValueError(f"{where}: translation/scale shapes {self.translation.shape}/{self.scale.shape} do not match {N} avatars")
        for name, arr in (("k", k), ("centers", c), ("translation", self.translation), ("scale", self.scale)):
            if not np.all(np.isfinite(arr)):
                bad = int(np.flatnonzero(~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1))[0])
                raise ValueError(f"{where}: {name} has NaN or infinite values (first at avatar {bad})")
        if np.any(k < 0):
            bad = int(np.argwhere((k < 0).any(axis=1))[0, 0])
            raise ValueError(f"{where}: negative k (first at avatar {bad}, '{self.names[bad]}'); k must be >= 0")
        if np.any(self.scale <= 0):
            raise ValueError(f"{where}: scale must be > 0")
        for key, val in self.metrics.items():
            if val.shape[:1] != (N,):
                raise ValueError(f"{where}: metric '{key}' has shape {val.shape}, need ({N},)")

    def __len__(self) -> int:
        return len(self.k)

    @property
    def n(self) -> int:
        return int(self.k.shape[1])

    @classmethod
    def from_descriptors(cls, desc, **kwargs) -> "AvatarSet":
        """A set from descriptors of shape (N, n, 4), rows (k, x, y, z); `kwargs` as in the constructor."""
        desc = np.asarray(desc)
        if desc.ndim != 3 or desc.shape[-1] != 4:
            raise ValueError(f"AvatarSet.from_descriptors: need shape (N, n, 4) of (k, x, y, z), got {desc.shape}")
        return cls(k=desc[..., 0], centers=desc[..., 1:], **kwargs)

    def take(self, index) -> "AvatarSet":
        """The avatars at `index` (integer indices or a boolean mask of length N), with their names,
        frames and per-avatar metrics; units, source and meta are kept."""
        index = np.asarray(index)
        if index.dtype == bool and index.shape != (len(self),):
            raise ValueError(f"AvatarSet.take: a mask of shape {index.shape} for {len(self)} avatars")
        idx = np.flatnonzero(index) if index.dtype == bool else index.reshape(-1).astype(np.int64)
        return dataclasses.replace(
            self,
            k=self.k[idx],
            centers=self.centers[idx],
            names=[self.names[i] for i in idx],
            translation=self.translation[idx],
            scale=self.scale[idx],
            metrics={key: val[idx] for key, val in self.metrics.items()},
        )

    def __getitem__(self, i: int) -> Metaball:
        return Metaball(k=self.k[i], centers=self.centers[i])

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def vectors(self) -> np.ndarray:
        """Descriptors at physical size (k·scale², centers·scale), flattened for the VAE: (N, 4n)."""
        p = self.physical()
        return Metaball(p.k, p.centers).to_vector()

    def physical(self) -> "AvatarSet":
        """The set at physical size (k·scale², centers·scale, scale 1), still centred on each grain."""
        s = self.scale
        return dataclasses.replace(
            self, k=self.k * s[:, None] ** 2, centers=self.centers * s[:, None, None], scale=np.ones_like(s)
        )

    def sorted_by_weight(self) -> "AvatarSet":
        """The same avatars with each one's control points sorted by k, largest first.

        The order of control points does not change a solid, but the VAE reads a descriptor as a
        vector: a shared order (slot 0 = the largest sphere, switched-off points last) lets
        one slot mean the same thing across grains.
        """
        order = np.argsort(-self.k, axis=1, kind="stable")
        return dataclasses.replace(
            self,
            k=np.take_along_axis(self.k, order, axis=1),
            centers=np.take_along_axis(self.centers, order[..., None], axis=1),
        )

    def in_scan_frame(self, i: int) -> Metaball:
        """Avatar i placed back in scan coordinates (undoing centring and scaling)."""
        s = self.scale[i]
        return Metaball(k=self.k[i] * s * s, centers=self.centers[i] * s + self.translation[i])

    def save(self, path: str | os.PathLike) -> Path:
        """Write the set to one `.npz` file, atomically."""
        path = Path(path)
        header = {
            "format": AVATAR_FORMAT,
            "version": AVATAR_FORMAT_VERSION,
            "units": self.units,
            "source": self.source,
            "meta": self.meta,
            "metrics": sorted(self.metrics),
        }
        arrays = {
            "k": self.k,
            "centers": self.centers,
            "names": np.array(self.names, dtype=str),
            "translation": self.translation,
            "scale": self.scale,
        }
        arrays.update({f"metric__{a}": b for a, b in self.metrics.items()})
        return write_npz(path, arrays, header)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "AvatarSet":
        """Read a set written by `save`; every problem is a ValueError that names the file."""
        path = Path(path)
        data, header = read_npz(path, AVATAR_FORMAT, AVATAR_FORMAT_VERSION, "avatar")
        missing = [key for key in ("k", "centers", "names", "translation", "scale") if key not in data]
        if missing:
            raise ValueError(f"{path}: avatar file lacks {missing}")
        metrics = {key[len("metric__"):]: val for key, val in data.items() if key.startswith("metric__")}
        obj = cls.__new__(cls)
        obj.k, obj.centers = data["k"], data["centers"]
        obj.names = [str(x) for x in data["names"]]
        obj.translation, obj.scale = data["translation"], data["scale"]
        obj.units, obj.source = header.get("units", ""), header.get("source", "")
        obj.metrics, obj.meta = metrics, header.get("meta", {})
        obj.validate(where=str(path))
        return obj

    def write_text(self, folder: str | os.PathLike) -> list[Path]:
        """One JSON and one CSV per avatar, for people who read them by hand."""
        folder = Path(folder)
        out = []
        for i, name in enumerate(self.names):
            record = {
                "name": name,
                "units": self.units,
                "source": self.source,
                "translation": self.translation[i].tolist(),
                "scale": float(self.scale[i]),
                "metrics": {a: json_default(b[i]) for a, b in self.metrics.items()},
                "control_points": [
                    {"k": float(kk), "x": float(x), "y": float(y), "z": float(z)}
                    for kk, (x, y, z) in zip(self.k[i], self.centers[i])
                ],
            }
            js = folder / f"{name}.json"
            atomic_write(js, lambda t, r=record: Path(t).write_text(json.dumps(r, indent=1)))
            rows = "k,x,y,z\n" + "".join(
                f"{kk!r},{x!r},{y!r},{z!r}\n" for kk, (x, y, z) in zip(self.k[i].tolist(), self.centers[i].tolist())
            )
            cs = folder / f"{name}.csv"
            atomic_write(cs, lambda t, s=rows: Path(t).write_text(s))
            out += [js, cs]
        return out

    def padded(self, n: int) -> "AvatarSet":
        """The same avatars with n control points each: the added points have k = 0 at the grain's
        centroid, which changes no solid (the field is a sum of k / r²). Mixed-n avatars (the
        serializer's n=auto) live in one set this way."""
        extra = int(n) - self.n
        if extra < 0:
            raise ValueError(f"AvatarSet.padded: cannot pad {self.n} control points down to {n}")
        if extra == 0:
            return self
        N = len(self)
        return dataclasses.replace(self, k=np.concatenate([self.k, np.zeros((N, extra), self.k.dtype)], axis=1),
                                   centers=np.concatenate([self.centers, np.zeros((N, extra, 3), self.centers.dtype)], axis=1))

    @classmethod
    def concatenate(cls, sets: Sequence["AvatarSet"], **kwargs) -> "AvatarSet":
        """Join sets (e.g. shards of one data set); sets of different n are padded to the largest
        (`padded`)."""
        if not sets:
            raise ValueError("no avatar sets to concatenate")
        n = max(s.n for s in sets)
        sets = [s.padded(n) for s in sets]
        keys = set.intersection(*(set(s.metrics) for s in sets))
        return cls(
            k=np.concatenate([s.k for s in sets]),
            centers=np.concatenate([s.centers for s in sets]),
            names=[x for s in sets for x in s.names],
            translation=np.concatenate([s.translation for s in sets]),
            scale=np.concatenate([s.scale for s in sets]),
            units=kwargs.get("units", sets[0].units),
            source=kwargs.get("source", sets[0].source),
            metrics={key: np.concatenate([s.metrics[key] for s in sets]) for key in sorted(keys)},
            meta=kwargs.get("meta", sets[0].meta),
        )
