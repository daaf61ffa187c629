"""Elongated, plate-like and shelly synthetic grains: rods, plates and hollow or perforated shells.

These are the grains a distance-transform watershed cuts into pieces (a rod or a plate has a ridge
of equal distance values, a shell a thin wall around a void), made to test segmentation against
true labels (mbgen.synth.volume). Each is the zero set of an implicit function sampled on a grid
and meshed by marching cubes, like mbgen.synth.grains, in physical units:

- ``rod``: a capsule (a cylinder with hemispherical ends), length L tip to tip, width L / aspect;
- ``plate``: an ellipsoid a ≥ b ≫ c, a = L / 2, b = a · breadth, c = a · thickness;
- ``shell``: an ellipsoidal shell of outer length L and wall thickness t (a fraction of the shorter
  outer semi-axis); closed (a hollow grain), perforated by round holes through one wall, or open
  (a half shell, cut across its short axis, like a bivalve valve).

Every knob is in conf/data/synth/<kind>.yaml; each grain is turned by a uniformly random rotation.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import trimesh
from skimage import measure

__all__ = ["SHAPES", "make_shaped_grain"]

SHAPES = ("rod", "plate", "shell")


def _uniform(rng, bounds):
    lo, hi = (float(b) for b in bounds)
    return float(rng.uniform(lo, hi))


def _ellipsoid(x, axes):
    # |x / axes| - 1 scaled by the shortest axis: a signed field, exact on the axes' ends
    return (np.linalg.norm(x / axes, axis=-1) - 1.0) * float(np.min(axes))


def make_shaped_grain(params: Mapping[str, Any], rng: np.random.Generator) -> trimesh.Trimesh:
    """One rod, plate or shell (``params["shape"]``) from its knobs and a random generator.

    Returns
    -------
    trimesh.Trimesh
        Closed, positively wound, centred on its centroid; ``metadata`` holds units, shape,
        equivalent_diameter (of the solid), envelope_volume (solid and enclosed or cupped void,
        for shells) and the drawn parameters.
    """
    from mbgen.synth.grains import _clipped_normal, _rotation_matrix

    shape = str(params["shape"])
    if shape not in SHAPES:
        raise ValueError(f"unknown grain shape {shape!r}; known: rough, {', '.join(SHAPES)}")
    length = _clipped_normal(rng, params["length_mean"], params["length_std"], params["length_min"], params["length_max"])
    drawn: dict[str, Any] = {"shape": shape, "length": length}
    if shape == "rod":
        aspect = _uniform(rng, params["aspect"])
        r = 0.5 * length / aspect
        half = 0.5 * length - r
        drawn["aspect"] = aspect

        def field(x):
            along = np.clip(x[..., 0], -half, half)
            return np.sqrt((x[..., 0] - along) ** 2 + x[..., 1] ** 2 + x[..., 2] ** 2) - r

        extent = np.array([0.5 * length, r, r])
    elif shape == "plate":
        a = 0.5 * length
        axes = np.array([a, a * _uniform(rng, params["breadth"]), a * _uniform(rng, params["thickness"])])
        drawn["axes"] = tuple(axes)

        def field(x):
            return _ellipsoid(x, axes)

        extent = axes
    else:
        a = 0.5 * length
        outer = np.array([a, a * _uniform(rng, params["breadth"]), a * _uniform(rng, params["height"])])
        wall = float(outer.min()) * _uniform(rng, params["wall"])
        inner = outer - wall
        style = rng.choice(["closed", "perforated", "open"], p=np.asarray(params["style_probability"], float))
        holes = []
        if style == "perforated":
            for _ in range(int(rng.integers(int(params["holes"][0]), int(params["holes"][1]) + 1))):
                d = rng.normal(size=3)
                holes.append((d / np.linalg.norm(d), float(outer[1:].min()) * _uniform(rng, params["hole_radius"])))
        drawn.update(axes=tuple(outer), wall=wall, style=str(style), holes=len(holes))

        def field(x):
            f = np.maximum(_ellipsoid(x, outer), -_ellipsoid(x, inner))
            for d, rh in holes:
                along = x @ d
                perp = np.linalg.norm(x - along[..., None] * d, axis=-1)
                f = np.maximum(f, -np.maximum(perp - rh, -along))
            if style == "open":
                # keep the lower half, a cup; the cut is off the grid's nodes (a zero on a node
                # leaves marching cubes' surface open there)
                f = np.maximum(f, x[..., 2] - 0.1371 * wall)
            return f

        extent = outer
    n = int(params["resolution"])
    # the grid step is a fraction of the thinnest part so that walls stay closed
    box = 1.15 * extent + 2.0 * (extent.max() / n)
    axes_1d = [np.linspace(-b, b, max(8, int(np.ceil(2 * b / (2 * extent.max() / n))) + 1)) for b in box]
    grid = np.stack(np.meshgrid(*axes_1d, indexing="ij"), axis=-1)
    f = field(grid)
    f[[0, -1], :, :] = f[:, [0, -1], :] = f[:, :, [0, -1]] = np.abs(f).max()
    spacing = tuple(float(ax[1] - ax[0]) for ax in axes_1d)
    verts, faces, _, _ = measure.marching_cubes(f, level=0.0, spacing=spacing)
    # marching cubes' own indexed mesh, unprocessed: its vertices are float32, and two vertices on
    # the edges around a node a hair from the surface can round to one point, which trimesh's
    # vertex merging then fuses into an open mesh (a closed shell of
    # `experiments/segment/whole.py --seeds 3` did); the indexing is already shared
    mesh = trimesh.Trimesh(verts.astype(np.float64) - box, faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    if shape == "shell" and drawn["style"] != "closed":
        # a hole grazing the wall leaves slivers beside the shell; a closed shell's inner surface
        # is a body of its own and must stay
        mesh = max(mesh.split(only_watertight=False), key=lambda m: abs(m.volume))
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError(f"synthetic {shape} mesh is not closed ({drawn}, watertight {mesh.is_watertight}, winding {mesh.is_winding_consistent}, volume {mesh.volume}); raise `resolution`")  # pragma: no cover
    envelope = float(np.sum(_envelope(f, shape)) * np.prod(spacing))
    mesh.apply_translation(-mesh.center_mass)
    mesh.apply_transform(_rotation_matrix(rng))
    mesh.metadata.update(units=params["units"], equivalent_diameter=float(np.cbrt(6.0 * mesh.volume / np.pi)),
                         envelope_volume=envelope, **drawn)
    return mesh


def _envelope(f, shape):
    from scipy import ndimage

    solid = f < 0
    return ndimage.binary_fill_holes(solid) if shape == "shell" else solid
