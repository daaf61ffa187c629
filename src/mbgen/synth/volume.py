"""XRCT-like greyscale volumes of packed synthetic grains, with ground-truth labels.

Packing: grains fall one at a time along axis 0 (gravity towards plane 0) onto the pile, from the
best of a few random lateral positions (the one that comes to rest lowest, which is what settling
tends to), then slide downhill while a lateral step lets them drop lower. Lateral positions are
whole voxels; the drop is continuous: a grain stops where its exact surface (ray crossings of the
mesh, `column_extent`) first touches the pile's top surface, sampled on supersample² columns per
voxel column, so grains touch without overlapping. Until 2026-12-17 a grain stopped at the first
voxel-centre contact, so the meshes of touching grains overlapped by up to about a voxel and a flat
contact fused into solid with no partial-volume dimming (experiments/segment/README.md). This is a
drop-and-stick packing, looser than a shaken one but with real contacts, which is what matters for
segmentation (touching grains must be split).

Imaging: each grain's partial-volume fraction (supersampled inside tests, see `voxel_fraction`)
sets the attenuation between background and grain values; then a Gaussian point-spread function,
additive Gaussian noise and quantisation to the output dtype. Default values follow the real scan
../shared/data/xrct/snow.tif (background ≈ 13,800 ± 3,300, grains ≈ 31,800 ± 2,600 in uint16).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import trimesh
from scipy import ndimage

from mbgen.synth.grains import _defaults, make_grains
from mbgen.synth.voxels import column_extent, voxel_fraction, voxelize

__all__ = ["make_volume", "pack_grains", "volume_params"]


def volume_params(kind: str, **overrides: Any) -> dict:
    """The `volume` block of conf/data/synth/<kind>.yaml with overrides (unknown keys fail)."""
    params = _defaults(kind)["volume"]
    unknown = sorted(set(overrides) - set(params))
    if unknown:
        raise ValueError(f"volume synthesis: unknown knob(s) {unknown}; known: {sorted(params)}")
    params.update(overrides)
    return params


def pack_grains(
    grains: Sequence[trimesh.Trimesh],
    shape: tuple[int, int, int],
    voxel_size: float,
    *,
    rng: np.random.Generator | int = 0,
    tries: int = 8,
    margin: int = 1,
    supersample: int = 3,
    settle_steps: int = 50,
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Drop grains into a box of voxels; returns labels, partial-volume fraction and placed indices.

    Parameters
    ----------
    grains : sequence of trimesh.Trimesh
        Closed meshes in the unit of `voxel_size`, placed in the given order.
    shape : (n0, n1, n2)
        Box size in voxels; gravity points to plane 0.
    voxel_size : float
    rng : numpy.random.Generator or int
    tries : int
        Random lateral positions tried per grain; the lowest resting one wins.
    margin : int
        Empty voxels kept between grains and the box faces (0 lets grains touch the faces).
    supersample : int
        Sub-samples per axis for the partial-volume fraction, and sub-columns per axis for the
        contact test (made odd).
    settle_steps : int
        Most lateral slides (of up to 2 voxels each) a grain makes downhill after landing.

    Returns
    -------
    labels : ndarray of int32, shape `shape`
        0 = background, i + 1 = the i-th placed grain (voxel centre inside the grain).
    fraction : ndarray of float32, shape `shape`
        Volume fraction of each voxel occupied by grains, in [0, 1].
    placed : list of int
        Index into `grains` of each label (label l is grains[placed[l - 1]]); grains that found no
        room are skipped.
    """
    rng = np.random.default_rng(rng)
    shape = tuple(int(s) for s in shape)
    labels = np.zeros(shape, dtype=np.int32)
    fraction = np.zeros(shape, dtype=np.float32)
    s = max(1, int(supersample))
    if s % 2 == 0:
        s += 1  # an odd count puts a sub-column on every voxel-centre column
    # height of the pile's top surface over each sub-column (s × s per voxel column), in voxel
    # index coordinates along axis 0; the floor is the lower face of plane `margin`
    pile = np.full((shape[1] * s, shape[2] * s), margin - 0.5)
    placed: list[int] = []
    h = float(voxel_size)
    shift = np.array([0.0, -0.5 * (s - 1) / s, -0.5 * (s - 1) / s])
    for gi, mesh in enumerate(grains):
        base = np.floor(mesh.bounds[0] / h).astype(int) - 1
        ext = np.ceil(mesh.bounds[1] / h).astype(int) + 2 - base
        # the grain's exact bottom and top surface over the sub-columns, in its local voxel
        # coordinates (local voxel 0 = mesh voxel `base`)
        bottom, top = column_extent(mesh, h / s, (base + shift) * h, (1, ext[1] * s, ext[2] * s))
        cols = np.isfinite(bottom)
        if not cols.any():
            continue
        bottom, top = bottom / s, top / s  # sub-voxel grid units → voxels (same origin on axis 0)
        nz = np.argwhere(cols)
        a0, a1 = nz.min(axis=0), nz.max(axis=0)
        lo1 = -((a0[0] - margin * s) // s)
        lo2 = -((a0[1] - margin * s) // s)
        hi1 = ((shape[1] - margin) * s - 1 - a1[0]) // s
        hi2 = ((shape[2] - margin) * s - 1 - a1[1]) // s
        if hi1 < lo1 or hi2 < lo2:
            continue
        # the grain's occupied sub-columns, cropped (every offset tried keeps them inside the box)
        bottom, top, cols = (v[a0[0] : a1[0] + 1, a0[1] : a1[1] + 1] for v in (bottom, top, cols))

        def window(o1, o2):
            return pile[o1 * s + a0[0] : o1 * s + a1[0] + 1, o2 * s + a0[1] : o2 * s + a1[1] + 1]

        def rest(o1, o2):
            # lowest lift of the grain that leaves every sub-column's bottom on or above the pile
            return float(np.max((window(o1, o2) - bottom)[cols]))

        best = None
        for _ in range(int(tries)):
            o1 = int(rng.integers(lo1, hi1 + 1))
            o2 = int(rng.integers(lo2, hi2 + 1))
            o0 = rest(o1, o2)
            if best is None or o0 < best[0]:
                best = (o0, o1, o2)
        # settle: slide downhill over the pile while a lateral step lets the grain drop lower
        # (a grain resting on one contact would roll off it under gravity)
        for _ in range(int(settle_steps)):
            o0, o1, o2 = best
            steps = [(o1 + d1, o2 + d2) for d1 in (-2, -1, 0, 1, 2) for d2 in (-2, -1, 0, 1, 2) if d1 or d2]
            moves = [(rest(a, b), a, b) for a, b in steps if lo1 <= a <= hi1 and lo2 <= b <= hi2]
            low = min(moves) if moves else best
            if low[0] >= o0:
                break
            best = low
        dz, o1, o2 = best
        if dz + float(np.max(top[cols])) > shape[0] - margin - 0.5:
            continue
        # world voxel coordinates = mesh voxel coordinates − base + (dz, o1, o2)
        move = np.array([dz, o1, o2], dtype=float) - base
        box_lo = np.maximum(np.floor(mesh.bounds[0] / h + move).astype(int) - 1, 0)
        box_hi = np.minimum(np.ceil(mesh.bounds[1] / h + move).astype(int) + 2, shape)
        origin = (box_lo - move) * h  # mesh position of the box's voxel (0, 0, 0) centre
        box = tuple(int(b - a) for a, b in zip(box_lo, box_hi))
        sl = tuple(slice(int(a), int(b)) for a, b in zip(box_lo, box_hi))
        mask = voxelize(mesh, h, origin, box)
        # the pile is below the grain in every sampled column, so the voxel centres cannot collide
        mask &= labels[sl] == 0
        labels[sl][mask] = len(placed) + 1
        frac = voxel_fraction(mesh, h, origin, box, supersample=supersample)
        view = fraction[sl]
        np.minimum(view + frac, 1.0, out=view)
        w = window(o1, o2)
        w[cols] = np.maximum(w[cols], dz + top[cols])
        placed.append(gi)
    return labels, fraction, placed


def make_volume(
    kind: str = "ottawa",
    count: int = 50,
    *,
    seed: int = 0,
    grains: Sequence[trimesh.Trimesh] | None = None,
    grain_overrides: dict | None = None,
    **overrides: Any,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """An XRCT-like greyscale volume of packed grains and its ground-truth label volume.

    Parameters
    ----------
    kind : {"ottawa", "cobble"}
        Population (grains and the `volume` knobs of conf/data/synth/<kind>.yaml).
    count : int
        Grains to make and drop (ignored when `grains` is given); those without room are skipped.
    seed : int
        Seeds the grains, the packing and the noise.
    grains : sequence of trimesh.Trimesh, optional
        Your own closed grain meshes, in the population's unit.
    grain_overrides : dict, optional
        Generator knobs for `make_grains`.
    **overrides
        Volume knobs: shape, voxel_size, tries, margin, supersample, background, grain, psf_sigma,
        noise_sigma, dtype.

    Returns
    -------
    volume : ndarray of shape `shape`, dtype `dtype`
        Greyscale, axes (plane, row, column); grains bright.
    labels : ndarray of int32, shape `shape`
        Ground truth: 0 = background, 1..N the placed grains.
    info : dict
        voxel_size, units, count (grains placed), placed (index of each label's grain in the
        grain list), packing fraction.
    """
    p = volume_params(kind, **overrides)
    ss = np.random.SeedSequence(int(seed))
    s_grains, s_pack, s_noise = ss.spawn(3)
    if grains is None:
        grains = make_grains(kind, count, seed=s_grains, **(grain_overrides or {}))
    h = float(p["voxel_size"])
    labels, fraction, placed = pack_grains(
        grains, tuple(p["shape"]), h, rng=np.random.default_rng(s_pack), tries=p["tries"],
        margin=p["margin"], supersample=p["supersample"], settle_steps=p["settle_steps"],
    )
    image = p["background"] + (p["grain"] - p["background"]) * fraction.astype(np.float64)
    if p["psf_sigma"] > 0:
        image = ndimage.gaussian_filter(image, sigma=p["psf_sigma"])
    image += np.random.default_rng(s_noise).normal(0.0, p["noise_sigma"], size=image.shape)
    dtype = np.dtype(p["dtype"])
    if dtype.kind in "ui":
        info_t = np.iinfo(dtype)
        image = np.clip(np.rint(image), info_t.min, info_t.max)
    volume = image.astype(dtype)
    info = {"voxel_size": h, "units": grains[0].metadata.get("units") if grains else None, "count": len(placed),
            "placed": placed, "packing_fraction": float(fraction.mean())}
    return volume, labels, info
