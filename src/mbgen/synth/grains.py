"""Synthetic grains: an ellipsoid times a Gaussian random field on the sphere, plus lobes and dents.

A grain is the zero set of an implicit function on a grid, meshed by marching cubes:

    F(x) = |x| - R(x/|x|),   R(u) = r_ellipsoid(u; a, b, c) · exp(g(u)),
    g(u) = Σ_{l=l0..L} Σ_m a_lm Y_lm(u),   a_lm ~ N(0, C_l),  C_l ∝ l^(-s)

with real spherical harmonics Y_lm. Low degrees change the form (roundness), high degrees the
roughness. A fused lobe is a smooth union with a second, smaller body and a dent is a ball taken
away; both make the solid non-star-shaped, which is where star-shaped descriptors (a radius per
direction) fail and metaballs should not. Every knob is in conf/data/synth/<population>.yaml.

The mesh is scaled to the drawn equivalent diameter (6V/π)^(1/3) exactly, centred on its centroid
and turned by a uniformly random rotation.
"""

from __future__ import annotations

import functools
from typing import Any, Mapping

import numpy as np
import trimesh
from scipy.interpolate import RegularGridInterpolator
from scipy.spatial.transform import Rotation
from scipy.special import sph_harm_y
from skimage import measure

__all__ = ["POPULATIONS", "make_grain", "make_grains", "population_params"]

POPULATIONS = ("ottawa", "cobble", "rod", "plate", "shell")


def population_params(kind: str, **overrides: Any) -> dict:
    """The generator knobs of a named population (conf/data/synth/<kind>.yaml) with overrides.

    Raises
    ------
    ValueError
        For an unknown population or an override that names no knob.
    """
    if kind not in POPULATIONS:
        raise ValueError(f"unknown grain population {kind!r}; known: {', '.join(POPULATIONS)}")
    import dataclasses

    from mbgen.config import SynthConfig

    known = {f.name for f in dataclasses.fields(SynthConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"population {kind!r}: unknown generator knob(s) {unknown}; known: {sorted(known)}")
    # the segment stage passes every knob (its data.synth): composing the population's file, a
    # whole Hydra compose (~1 s), would give values that are all replaced
    params = {} if known <= set(overrides) else _defaults(kind)
    params.update(overrides)
    return params


def _defaults(kind: str) -> dict:
    """conf/data/synth/<kind>.yaml as plain values, composed and checked as in the app."""
    if kind not in POPULATIONS:
        raise ValueError(f"unknown grain population {kind!r}; known: {', '.join(POPULATIONS)}")
    import dataclasses

    from mbgen.config import group_defaults

    return dataclasses.asdict(group_defaults("data/synth", kind))


def make_grains(kind: str, count: int, *, seed: int | np.random.SeedSequence = 0, **overrides: Any) -> list[trimesh.Trimesh]:
    """Make `count` closed synthetic grain meshes of a named population, in physical units.

    Parameters
    ----------
    kind : {"ottawa", "cobble", "rod", "plate", "shell"}
        Population: Ottawa-like sand (µm, equivalent diameter ≈ 503 µm), cobble-like stones (m),
        or the rods, plates and hollow / perforated / open shells of mbgen.synth.shapes (µm).
    count : int
        Number of grains.
    seed : int or numpy.random.SeedSequence
        Grain i depends only on (seed, i), so the first grains do not change with `count`.
    **overrides
        Generator knobs replacing those of conf/data/synth/<kind>.yaml (e.g. ``roughness=0.1``).

    Returns
    -------
    list of trimesh.Trimesh
        Watertight, consistently wound (positive volume) meshes centred on their centroids;
        ``mesh.metadata`` holds the population, units and the drawn parameters.
    """
    if int(count) < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    params = population_params(kind, **overrides)
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    meshes = []
    for i, child in enumerate(ss.spawn(int(count))):
        mesh = make_grain(params, np.random.default_rng(child))
        mesh.metadata.update(population=kind, index=i)
        meshes.append(mesh)
    return meshes


def _clipped_normal(rng, mean, std, lo, hi):
    return float(np.clip(rng.normal(mean, std), lo, hi))


@functools.lru_cache(maxsize=8)
def _sh_table(degree_min: int, degree_max: int, rows: int):
    """Real spherical harmonics on a (rows, 2·rows) polar × azimuth grid, and the grid itself."""
    theta = (np.arange(rows) + 0.5) * np.pi / rows
    phi = np.arange(2 * rows) * np.pi / rows
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    basis, degrees = [], []
    for ell in range(degree_min, degree_max + 1):
        for m in range(-ell, ell + 1):
            y = sph_harm_y(ell, abs(m), tt, pp)
            # real harmonics: orthonormal on the sphere, like the complex ones
            if m > 0:
                y = np.sqrt(2.0) * y.real
            elif m < 0:
                y = np.sqrt(2.0) * y.imag
            else:
                y = y.real
            basis.append(y)
            degrees.append(ell)
    return theta, phi, np.stack(basis, axis=-1), np.array(degrees)


def _random_field(params, rng, sigma):
    """Log-radius g on the lat-long table: a_lm ~ N(0, C_l) scaled to pointwise std `sigma`."""
    theta, phi, basis, degrees = _sh_table(int(params["degree_min"]), int(params["degree_max"]), int(params["table_rows"]))
    power = degrees.astype(float) ** (-float(params["spectral_slope"]))
    # pointwise variance of Σ a_lm Y_lm is Σ_l (2l+1)/(4π) C_l = Σ over (l, m) of C_l / (4π)
    power *= sigma**2 / (power.sum() / (4.0 * np.pi))
    coeffs = rng.normal(size=power.shape) * np.sqrt(power)
    return theta, phi, basis @ coeffs


def _smooth_min(a, b, k):
    if k <= 0:
        return np.minimum(a, b)
    # polynomial smooth minimum: equals min(a, b) when |a - b| > k, blends into a fillet otherwise
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def make_grain(params: Mapping[str, Any], rng: np.random.Generator) -> trimesh.Trimesh:
    """One grain from a knob dictionary (see `population_params`) and a random generator."""
    if params.get("shape", "rough") != "rough":
        from mbgen.synth.shapes import make_shaped_grain

        return make_shaped_grain(params, rng)
    d_eq = _clipped_normal(rng, params["diameter_mean"], params["diameter_std"], params["diameter_min"], params["diameter_max"])
    lo = float(params["ratio_min"])
    elong = _clipped_normal(rng, params["elongation_mean"], params["elongation_std"], lo, 1.0)
    flat = _clipped_normal(rng, params["flatness_mean"], params["flatness_std"], lo, 1.0)
    axes = np.array([1.0, elong, elong * flat])
    axes /= np.cbrt(axes.prod())  # unit-volume-sphere scale; the final size is set below
    sigma = float(params["roughness"]) * float(np.exp(rng.normal(0.0, params["roughness_log_std"])))
    theta, phi, g = _random_field(params, rng, sigma)

    # the radius table, periodic in azimuth for interpolation
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    u = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], axis=-1)
    r_table = np.exp(g) / np.sqrt(np.sum((u / axes) ** 2, axis=-1))
    r_mean = float(r_table.mean())
    theta_ext = np.concatenate([[0.0], theta, [np.pi]])
    r_ext = np.concatenate([np.full((1, r_table.shape[1]), r_table[0].mean()), r_table, np.full((1, r_table.shape[1]), r_table[-1].mean())])
    phi_ext = np.concatenate([phi, [2 * np.pi]])
    r_ext = np.concatenate([r_ext, r_ext[:, :1]], axis=1)
    radius = RegularGridInterpolator((theta_ext, phi_ext), r_ext)

    def radius_at(direction):
        d = direction / np.linalg.norm(direction)
        t = np.arccos(np.clip(d[2], -1, 1))
        p = np.mod(np.arctan2(d[1], d[0]), 2 * np.pi)
        return float(radius([[t, p]])[0])

    features = {"lobe": False, "dent": False}
    extra = []  # (kind, centre, radius)
    if rng.random() < params["lobe_probability"]:
        direction = rng.normal(size=3)
        rad = r_mean * rng.uniform(*params["lobe_radius"])
        centre = direction / np.linalg.norm(direction) * radius_at(direction) * rng.uniform(*params["lobe_offset"])
        extra.append(("lobe", centre, rad))
        features["lobe"] = True
    if rng.random() < params["dent_probability"]:
        direction = rng.normal(size=3)
        rad = r_mean * rng.uniform(*params["dent_radius"])
        depth = r_mean * rng.uniform(*params["dent_depth"])
        centre = direction / np.linalg.norm(direction) * (radius_at(direction) + rad - depth)
        extra.append(("dent", centre, rad))
        features["dent"] = True

    half = 1.1 * max([float(r_table.max())] + [float(np.linalg.norm(c) + r) for _, c, r in extra])
    n = int(params["resolution"])
    ax = np.linspace(-half, half, n)
    x = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)
    norm = np.linalg.norm(x, axis=1)
    t = np.arccos(np.clip(x[:, 2] / np.maximum(norm, 1e-12), -1, 1))
    p = np.mod(np.arctan2(x[:, 1], x[:, 0]), 2 * np.pi)
    f = norm - radius(np.stack([t, p], axis=1))
    for kind, centre, rad in extra:
        ball = np.linalg.norm(x - centre, axis=1) - rad
        if kind == "lobe":
            f = _smooth_min(f, ball, float(params["lobe_blend"]) * r_mean)
        else:
            f = np.maximum(f, -ball)
    f = f.reshape(n, n, n)
    # a closed surface needs the solid strictly inside the grid
    f[[0, -1], :, :] = f[:, [0, -1], :] = f[:, :, [0, -1]] = np.abs(f).max()
    verts, faces, _, _ = measure.marching_cubes(f, level=0.0, spacing=(ax[1] - ax[0],) * 3)

    def closed_body(processed: bool) -> trimesh.Trimesh:
        # processed: exactly the mesh made before the fallback existed (float32 vertices shifted as such)
        m = trimesh.Trimesh((verts if processed else verts.astype(np.float64)) - half, faces, process=processed)
        if m.volume < 0:
            m.invert()
        # a lobe can come out as a separate piece when it barely touches; keep the largest body
        bodies = m.split(only_watertight=False) if features["lobe"] else [m]
        return max(bodies, key=lambda b: abs(b.volume)) if len(bodies) > 1 else m

    def is_closed(m: trimesh.Trimesh) -> bool:
        return bool(m.is_watertight and m.is_winding_consistent and m.volume > 0)

    mesh = closed_body(True)
    if not is_closed(mesh):
        # trimesh's vertex merging can fuse two float32 vertices on the edges around a node a hair
        # from the surface into one point and open the mesh (data=ottawa_100 seed=2 did); marching
        # cubes' own indexing is already shared, so the unprocessed mesh is the closed one
        # (as in mbgen.synth.shapes); every grain that closed before is kept exactly as it was
        mesh = closed_body(False)
    if not is_closed(mesh):
        raise RuntimeError("synthetic grain mesh is not closed; raise `resolution`")  # pragma: no cover
    scale = d_eq / np.cbrt(6.0 * mesh.volume / np.pi)
    mesh.apply_translation(-mesh.center_mass)
    mesh.apply_scale(scale)
    mesh.apply_transform(_rotation_matrix(rng))
    mesh.metadata.update(
        units=params["units"], equivalent_diameter=d_eq, axis_ratios=(elong, flat), roughness=sigma, **features
    )
    return mesh


def _rotation_matrix(rng):
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    return m
