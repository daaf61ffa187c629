"""Greyscale XRCT volume → labelled grains (SPEC §1), with scikit-image and SciPy.

Steps: denoise (none / Gaussian / median / non-local means) → threshold (Otsu or a value; grains
bright) → fill holes → remove specks → split touching grains by a marker-controlled watershed on
the Euclidean distance transform (markers: h-maxima of the distance with h in physical units, or
peak_local_max with a minimum spacing in physical units) → drop grains cut by the volume border
and grains under a minimum voxel count (both counted in the report) → sequential labels.

Memory (a 512³ uint16 scan is 256 MiB): the volume is never copied to float64. Denoising writes
float32; the mask is bool (1 byte/voxel); the distance transform is computed once and kept as
float32 (SciPy's EDT needs a transient int32 feature transform, 12 bytes/voxel, freed at once);
labels are int32. Measured peak at 512³: 7.1 GiB for the whole process, more than these arrays
add up to (`python -m mbgen.bench segment`, experiments/segment).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy import ndimage

__all__ = ["SegmentResult", "grain_table", "match_labels", "segment_volume"]

DENOISERS = ("none", "gaussian", "median", "nl_means")
MARKERS = ("h_maxima", "peak_local_max")


@dataclasses.dataclass
class SegmentResult:
    """Labels (int32, 0 = background), the per-grain table and what each step did."""

    labels: np.ndarray
    table: Any  # pandas.DataFrame
    report: dict


def segment_volume(
    volume: np.ndarray,
    *,
    voxel_size: float = 1.0,
    denoise: str = "none",
    denoise_sigma: float = 1.0,
    threshold: str | float = "otsu",
    fill_holes: bool = True,
    min_speck_voxels: int = 64,
    watershed: bool = True,
    markers: str = "h_maxima",
    h: float = 1.0,
    min_distance: float = 20.0,
    drop_border: bool = True,
    min_voxels: int = 100,
    name: str = "volume",
    progress=None,
) -> SegmentResult:
    """Segment a greyscale volume of bright grains on a dark background.

    Parameters
    ----------
    volume : ndarray of shape (n0, n1, n2)
        Any real dtype; axes (plane, row, column).
    voxel_size : float
        Voxel edge length in physical units; `h`, `min_distance` and the table's lengths use it.
    denoise : {"none", "gaussian", "median", "nl_means"}
    denoise_sigma : float
        Gaussian σ in voxels; the median filter's size is 2·round(σ)+1; for non-local means the
        noise σ is estimated from the volume and this scales the patch distance.
    threshold : "otsu" or float
        Grain voxels are those above it (in the volume's grey units).
    fill_holes : bool
    min_speck_voxels : int
        Connected pieces of the mask with fewer voxels are removed before splitting.
    watershed : bool
        Split touching grains; False labels connected pieces.
    markers : {"h_maxima", "peak_local_max"}
    h : float
        h-maxima height of the distance map, physical units.
    min_distance : float
        peak_local_max spacing between markers, physical units.
    drop_border : bool
        Drop grains touching a face of the volume (cut by the field of view).
    min_voxels : int
        Drop grains with fewer voxels.
    name : str
        Names the input in error messages (e.g. its file).
    progress : callable, optional
        ``progress(iterable, desc=...)`` wrapper, e.g. mbgen.pipeline.progress.

    Returns
    -------
    SegmentResult

    Raises
    ------
    ValueError
        Empty, constant or non-finite volume; an unknown option; a threshold that leaves no grain
        voxels (or only grain voxels).
    """
    from mbgen.io.volumes import check_volume

    volume = check_volume(volume, name)
    if denoise not in DENOISERS:
        raise ValueError(f"{name}: unknown denoise {denoise!r}; choose one of {DENOISERS}")
    if markers not in MARKERS:
        raise ValueError(f"{name}: unknown markers {markers!r}; choose one of {MARKERS}")
    if not voxel_size > 0:
        raise ValueError(f"{name}: voxel_size must be > 0, got {voxel_size}")
    lo, hi = volume.min(), volume.max()
    if lo == hi:
        raise ValueError(f"{name}: volume is constant ({lo}); nothing to segment")

    steps = ["denoise", "threshold", "clean", "split", "filter"]
    it = iter(progress(steps, desc=f"segment {name}") if progress else steps)
    report: dict[str, float] = {}

    next(it)
    image = _denoise(volume, denoise, denoise_sigma)

    next(it)
    if isinstance(threshold, str):
        if threshold != "otsu":
            raise ValueError(f"{name}: threshold must be 'otsu' or a number, got {threshold!r}")
        from skimage.filters import threshold_otsu

        t = float(threshold_otsu(image))
    else:
        t = float(threshold)
    mask = image > t
    del image
    report["threshold"] = t
    n_fg = int(mask.sum())
    if n_fg == 0:
        raise ValueError(f"{name}: threshold {t:g} leaves no grain voxels (values span {lo}..{hi})")
    if n_fg == mask.size:
        raise ValueError(f"{name}: threshold {t:g} leaves no background (values span {lo}..{hi})")

    next(it)
    if fill_holes:
        mask = ndimage.binary_fill_holes(mask)
    if min_speck_voxels > 1:
        from skimage.morphology import remove_small_objects

        mask = remove_small_objects(mask, max_size=int(min_speck_voxels) - 1)
    report["solid_fraction"] = float(mask.mean())
    if not mask.any():
        raise ValueError(f"{name}: nothing is left after removing specks under {min_speck_voxels} voxels")

    next(it)
    if watershed:
        labels = _split(mask, float(voxel_size), markers, float(h), float(min_distance))
    else:
        labels = ndimage.label(mask)[0].astype(np.int32)
    del mask

    next(it)
    for _ in it:
        pass
    labels, counts = _filter(labels, drop_border, int(min_voxels))
    report.update(counts)
    table = grain_table(labels, voxel_size)
    return SegmentResult(labels=labels, table=table, report=report)


def _denoise(volume, method, sigma):
    if method == "none":
        return volume
    image = volume.astype(np.float32, copy=False)
    if method == "gaussian":
        return ndimage.gaussian_filter(image, sigma=sigma, output=np.float32)
    if method == "median":
        return ndimage.median_filter(image, size=2 * max(1, round(sigma)) + 1)
    from skimage.restoration import denoise_nl_means, estimate_sigma

    noise = float(estimate_sigma(image))
    span = max(1, round(2 * sigma))
    return denoise_nl_means(image, patch_size=3, patch_distance=span, h=0.8 * noise, sigma=noise,
                            fast_mode=True, preserve_range=True).astype(np.float32)


def _split(mask, voxel_size, markers, h, min_distance):
    from skimage.segmentation import watershed

    dist = ndimage.distance_transform_edt(mask, sampling=voxel_size).astype(np.float32)
    if markers == "h_maxima":
        from skimage.morphology import h_maxima

        peaks = h_maxima(dist, h).astype(bool)
        seeds = ndimage.label(peaks & mask)[0]
    else:
        from skimage.feature import peak_local_max

        spacing = max(1, int(round(min_distance / voxel_size)))
        coords = peak_local_max(dist, min_distance=spacing, labels=ndimage.label(mask)[0], exclude_border=False)
        seeds = np.zeros(mask.shape, dtype=np.int32)
        seeds[tuple(coords.T)] = np.arange(1, len(coords) + 1)
    np.negative(dist, out=dist)
    return watershed(dist, seeds, mask=mask).astype(np.int32, copy=False)


def _filter(labels, drop_border, min_voxels):
    from skimage.segmentation import relabel_sequential

    n = int(labels.max())
    counts = np.bincount(labels.ravel(), minlength=n + 1)
    border = _border_labels(labels, n)
    found = counts[1:] > 0
    drop = np.zeros(n + 1, dtype=bool)
    small = np.zeros(n + 1, dtype=bool)
    small[1:] = counts[1:] < min_voxels
    if drop_border:
        drop |= border
    drop |= small
    drop[0] = False
    lut = np.where(drop, 0, np.arange(n + 1)).astype(np.int32)
    labels = lut[labels]
    labels = relabel_sequential(labels)[0].astype(np.int32, copy=False)
    report = {
        "grains_found": int(found.sum()),
        "dropped_border": int((border[1:] & found).sum()) if drop_border else 0,
        "dropped_small": int((small[1:] & found & ~(border[1:] if drop_border else False)).sum()),
        "grains": int(labels.max()),
    }
    return labels, report


def _border_labels(labels, n):
    border = np.zeros(n + 1, dtype=bool)
    for axis in range(3):
        for index in (0, -1):
            border[np.unique(np.take(labels, index, axis=axis))] = True
    border[0] = False
    return border


def grain_table(labels: np.ndarray, voxel_size: float = 1.0):
    """Per-grain table of a label volume.

    Returns
    -------
    pandas.DataFrame with columns label, voxels, min0, min1, min2, max0, max1, max2 (voxel indices,
    max exclusive), touches_border, equivalent_diameter (physical, (6V/π)^(1/3)).
    """
    import pandas as pd

    n = int(labels.max()) if labels.size else 0
    counts = np.bincount(labels.ravel(), minlength=n + 1)
    border = _border_labels(labels, n)
    rows = []
    for lab, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        v = int(counts[lab])
        rows.append({
            "label": lab, "voxels": v,
            "min0": sl[0].start, "min1": sl[1].start, "min2": sl[2].start,
            "max0": sl[0].stop, "max1": sl[1].stop, "max2": sl[2].stop,
            "touches_border": bool(border[lab]),
            "equivalent_diameter": float(np.cbrt(6.0 * v / np.pi) * voxel_size),
        })
    columns = ["label", "voxels", "min0", "min1", "min2", "max0", "max1", "max2", "touches_border", "equivalent_diameter"]
    return pd.DataFrame(rows, columns=columns)


def match_labels(truth: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Best IoU of each true grain with any predicted grain.

    Parameters
    ----------
    truth, pred : ndarray of int, same shape
        Label volumes, 0 = background.

    Returns
    -------
    ndarray of shape (truth.max(),)
        IoU of true label l + 1 with the predicted label that overlaps it most (0 if none).
    """
    if truth.shape != pred.shape:
        raise ValueError(f"label volumes differ in shape: {truth.shape} vs {pred.shape}")
    nt, npred = int(truth.max()), int(pred.max())
    t, p = truth.ravel().astype(np.int64), pred.ravel().astype(np.int64)
    both = (t > 0) & (p > 0)
    pair = np.bincount(t[both] * (npred + 1) + p[both], minlength=(nt + 1) * (npred + 1)).reshape(nt + 1, npred + 1)
    size_t = np.bincount(t, minlength=nt + 1)
    size_p = np.bincount(p, minlength=npred + 1)
    union = size_t[:, None] + size_p[None, :] - pair
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, pair / union, 0.0)
    return iou[1:, 1:].max(axis=1) if npred else np.zeros(nt)
