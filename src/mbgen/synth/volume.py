"""XRCT-like greyscale volumes of packed synthetic grains, with ground-truth labels.

Packing: grains fall one at a time along axis 0 (gravity towards plane 0) onto the pile, from the
best of a few random lateral positions (the one that comes to rest lowest, which is what settling
tends to). A grain stops at the first voxel contact: its lowest voxel in some column lies directly
on an occupied voxel (or the floor), so every grain touches the pile, face-adjacent, with no
overlap; this is a drop-and-stick packing, looser than a shaken one but with real contacts, which
is what matters for segmentation (touching grains must be split).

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
from mbgen.synth.voxels import voxel_fraction, voxelize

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
        Sub-samples per axis for the partial-volume fraction.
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
    top = np.full(shape[1:], margin, dtype=np.int64)  # first free plane of each column
    placed: list[int] = []
    h = float(voxel_size)
    for gi, mesh in enumerate(grains):
        lo = np.floor(mesh.bounds[0] / h).astype(int) - 1
        local_shape = tuple(np.ceil(mesh.bounds[1] / h).astype(int) + 2 - lo)
        # the label mask is the voxels whose centres are inside (the partial-volume fraction,
        # computed only for grains that find room, is ≈ 0.5 on its border)
        mask = voxelize(mesh, h, lo * h, local_shape)
        if not mask.any():
            continue
        # place the mask's tight box; the fraction keeps its partial voxels one voxel around it
        nz = np.argwhere(mask)
        m0, m1 = nz.min(axis=0), nz.max(axis=0) + 1
        mask = mask[m0[0] : m1[0], m0[1] : m1[1], m0[2] : m1[2]]
        cols = mask.any(axis=0)
        bottom = np.where(cols, mask.argmax(axis=0), 0)
        height = mask.shape[0] - mask[::-1].argmax(axis=0)
        free1 = shape[1] - 2 * margin - mask.shape[1]
        free2 = shape[2] - 2 * margin - mask.shape[2]
        if free1 < 0 or free2 < 0:
            continue

        def rest(o1, o2):
            window = top[o1 : o1 + mask.shape[1], o2 : o2 + mask.shape[2]]
            return int(np.max((window - bottom)[cols]))

        best = None
        for _ in range(int(tries)):
            o1 = margin + int(rng.integers(0, free1 + 1))
            o2 = margin + int(rng.integers(0, free2 + 1))
            o0 = rest(o1, o2)
            if best is None or o0 < best[0]:
                best = (o0, o1, o2)
        # settle: slide downhill over the pile while a lateral step lets the grain drop lower
        # (a grain resting on one contact would roll off it under gravity)
        for _ in range(int(settle_steps)):
            o0, o1, o2 = best
            steps = [(o1 + d1, o2 + d2) for d1 in (-2, -1, 0, 1, 2) for d2 in (-2, -1, 0, 1, 2) if d1 or d2]
            moves = [(rest(a, b), a, b) for a, b in steps if margin <= a <= margin + free1 and margin <= b <= margin + free2]
            low = min(moves) if moves else best
            if low[0] >= o0:
                break
            best = low
        if best[0] + int(height[cols].max()) > shape[0] - margin:
            continue
        offset = np.array(best)
        sl = tuple(slice(o, o + n) for o, n in zip(offset, mask.shape))
        labels[sl][mask] = len(placed) + 1
        frac = voxel_fraction(mesh, h, lo * h, local_shape, supersample=supersample)
        _add_clipped(fraction, frac, offset - m0)
        window = top[sl[1], sl[2]]
        np.maximum(window, np.where(cols, offset[0] + height, 0), out=window)
        placed.append(gi)
    return labels, fraction, placed


def _add_clipped(target, values, offset):
    """target[offset + idx] += values[idx] where inside target, capped at 1."""
    src, dst = [], []
    for o, n, size in zip(offset, values.shape, target.shape):
        a, b = max(0, -o), min(n, size - o)
        if b <= a:
            return
        src.append(slice(a, b))
        dst.append(slice(o + a, o + b))
    view = target[tuple(dst)]
    np.minimum(view + values[tuple(src)], 1.0, out=view)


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
