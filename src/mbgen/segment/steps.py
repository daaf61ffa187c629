"""Greyscale XRCT volume → labelled whole grains (SPEC §1), with scikit-image, SciPy and PoreSpy.

Steps: denoise (none / Gaussian / median / non-local means) → threshold (Otsu or a value; grains
bright) → fill holes → remove specks → split touching grains by a marker-controlled watershed on
the Euclidean distance transform (by default of the voxels brighter than 0.8 of the way from the
threshold to the solid's grey, `split_level`: a contact between two grains is dimmed by the gap
between their surfaces, so flat contacts open that the threshold alone fuses) → merge regions the watershed cut out of one grain
(mbgen.segment.regions; never two regions more than `merge_depth_ratio` as deep as each other, nor
across a cut whose mean depth is under `merge_cut_fill` of its saddle: a contact fused at one spot) →
join regions that are pieces by the fragment check to the neighbour they were cut from
(`join_pieces`, on by default since 2026-12-17 night) → drop grains cut by the volume border, whole → fill each grain's own
pores → drop fragments (grains whose boundary lies against deep solid) and small grains → sequential
labels. Every drop is counted in the report.

Markers, scale-free by default (``markers="snow"``): local maxima of the lightly smoothed distance
map in a 5³ window (`peak_window`), thinned by PoreSpy's `trim_nearby_peaks` (a peak nearer to another peak than to
void goes: each peak's own depth is its spacing), as in PoreSpy's SNOW algorithm. The marker
spacing therefore follows the grains; the report gives the median marker depth it worked with.
``peak_local_max`` (a minimum spacing in physical units, or estimated as that median depth when
`min_distance` is None) and ``h_maxima`` (height in physical units) remain. PoreSpy's own
`find_peaks` (a spherical maximum filter on float64, 3 GiB more at 512³) and `trim_saddle_points`
(a Python loop over every peak) are not used: the merge step removes what they would.

The previous pipeline (no merge, no pore filling, no fragment check, peak_local_max markers) is
``segment_volume(..., markers="peak_local_max", min_distance=..., merge=False, fill_pores=False,
drop_fragments=False, split_level=0, join_pieces=False)``; the bench runs it as the baseline.

Memory (a 512³ uint16 scan is 256 MiB): the volume is never copied to float64. Denoising writes
float32; the mask is bool (1 byte/voxel); the distance transform (in voxels; with `split_level`
once of the mask for the solid's grey, once of the split's solid, and once more of the mask for
the fragment check after the watershed, each freed before the next) is
float32, from the `edt` package (`_edt`: SciPy's needs ~48 bytes/voxel of temporaries); labels are int32; region adjacency is counted from face pairs (`np.bincount`), never from
per-grain masks of the whole volume (`python -m mbgen.bench segment`, experiments/segment).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy import ndimage

from mbgen.segment.regions import fill_pores as _fill_pores
from mbgen.segment.regions import join_pieces as join_pieces_
from mbgen.segment.regions import fragment_share, joined_to, label_max, merge_regions

__all__ = ["SegmentResult", "grain_table", "match_labels", "report_markdown", "segment_volume"]

DENOISERS = ("none", "gaussian", "median", "nl_means")
MARKERS = ("snow", "h_maxima", "peak_local_max")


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
    markers: str = "snow",
    peak_window: int = 5,
    h: float = 1.0,
    min_distance: float | None = None,
    merge: bool = True,
    merge_ratio: float = 0.8,
    merge_depth_ratio: float | None = 2.0,
    merge_cut_fill: float | None = 0.15,
    join_pieces: bool = True,
    join_depth_ratio: float = 2.0,
    join_relative_depth: float | None = 0.6,
    split_level: float = 0.8,
    border_ratio: float = 0.6,
    fill_pores: bool = True,
    fragment_depth: float = 3.0,
    fragment_share_max: float = 0.05,
    drop_fragments: bool = True,
    drop_border: bool = True,
    min_voxels: int = 100,
    name: str = "volume",
    progress=None,
) -> SegmentResult:
    """Segment a greyscale volume of bright grains on a dark background into whole grains.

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
        Fill voids enclosed by solid before splitting (a hollow grain then splits like a full one).
    min_speck_voxels : int
        Connected pieces of the mask with fewer voxels are removed before splitting.
    watershed : bool
        Split touching grains; False labels connected pieces.
    markers : {"snow", "peak_local_max", "h_maxima"}
        Watershed markers (see the module docstring); "snow" needs no length.
    peak_window : int
        "snow" markers: edge of the cube window (voxels) in which a marker is a maximum of the
        smoothed distance map. Smaller gives more markers, so that a thick grain's basin does not
        flood far into a thin wall lying on it (the merge and `join_pieces` rejoin the extra cuts).
    h : float
        h-maxima height of the distance map, physical units.
    min_distance : float or None
        peak_local_max spacing between markers, physical units; None estimates it from the volume.
    merge : bool
        Merge regions cut out of one grain (mbgen.segment.regions.merge_regions).
    merge_ratio : float
        Merge neighbours when their cut's distance value is ≥ this share of the thinner one's
        largest distance value (dimensionless; a contact neck is far thinner than its grains).
    merge_depth_ratio : float or None
        Never merge two regions one of which is more than this many times as deep (largest
        distance value) as the other: the thinner side alone sets the merge test, so the tiles of
        a thin wall lying on a thick grain through a contact too bright to open would merge into
        the grain. None: no guard.
    merge_cut_fill : float or None
        Never merge across a cut whose mean distance value over its faces is below this share of
        its saddle (its largest): a cut through one grain is solid all across (mean about 1/3 to
        1/2 of the saddle), a contact between two grains fused at one spot too bright to open is
        dimmed, so void to the split, almost everywhere else (mbgen.segment.regions.merge_regions).
        None: no such test.
    join_pieces : bool
        After the merge, join each region whose boundary lies against deep solid of its
        neighbours over more than `fragment_share_max` (a piece by the fragment check) to the
        neighbour holding most of that boundary, until none is left
        (mbgen.segment.regions.join_pieces): the pieces of a thin curved wall, whose cuts each lie
        below `merge_ratio`.
    join_depth_ratio : float
        With `join_pieces`, a piece joins no neighbour more than this many times as thick or as
        thin as itself (largest distance value of each on the split's map): a thin wall lying on
        a thick grain through a bright contact is no piece of it.
    join_relative_depth : float or None
        With `join_pieces`, a neighbour's solid counts as deep from min(`fragment_depth`, this ×
        the neighbour's largest distance to void) voxels, so that the tiles of a wall only a
        little thicker than 2 × `fragment_depth` (deep solid along its middle only) are seen as
        pieces; None: `fragment_depth`, as the fragment check.
    split_level : float
        Split (markers, watershed, merge) on the distance map of the voxels brighter than this
        share of the way from the threshold to the solid's median grey, instead of the whole mask
        (0): a contact between grains, dimmed by the gap between their surfaces, is then void
        to the split even where it is above the threshold (walls lying face to face, plates on
        plates). Every voxel of the mask is still labelled.
    border_ratio : float
        With `drop_border`, a region joined to a border region by a cut at least this share as deep
        as the thinner of them (deeper than a contact neck, not deep enough to merge) is dropped
        with it, and so on from there: it is likely a piece of the border grain.
    fill_pores : bool
        Give each grain the voids it encloses (its surface is then the outer one) and report its
        intra-particle porosity; False keeps only the solid voxels in the labels.
    fragment_depth : float
        Voxels from void beyond which solid counts as deep, for the fragment check.
    fragment_share_max : float
        A grain with more than this share of its boundary against deep solid is a fragment.
    drop_fragments : bool
        Drop fragments (they are counted either way).
    drop_border : bool
        Drop grains touching a face of the volume (cut by the field of view), after merging, so
        no piece of a border grain is kept.
    min_voxels : int
        Drop grains with fewer voxels.
    name : str
        Names the input in error messages (e.g. its file).
    progress : callable, optional
        ``progress(iterable, desc=...)`` wrapper, e.g. mbgen.progress.progress.

    Returns
    -------
    SegmentResult
        ``report`` holds the threshold, solid fraction, markers and their median depth (physical
        units), marker spacing used by peak_local_max, regions merged, and the counts found /
        dropped (border, fragments, small) / kept; the table adds porosity and fragment share.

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
    if not 0 < merge_ratio:
        raise ValueError(f"{name}: merge_ratio must be > 0, got {merge_ratio}")
    for key, value in (("merge_depth_ratio", merge_depth_ratio), ("join_relative_depth", join_relative_depth),
                       ("merge_cut_fill", merge_cut_fill)):
        if value is not None and not value > 0:
            raise ValueError(f"{name}: {key} must be > 0 or None, got {value}")
    if not int(peak_window) >= 1:
        raise ValueError(f"{name}: peak_window must be >= 1 voxel, got {peak_window}")
    if not 0 <= split_level < 1:
        raise ValueError(f"{name}: split_level must be in [0, 1), got {split_level}")
    lo, hi = volume.min(), volume.max()
    if lo == hi:
        raise ValueError(f"{name}: volume is constant ({lo}); nothing to segment")

    steps = ["denoise", "threshold", "clean", "split", "merge", "filter"]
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
    if not split_level > 0:
        del image
    report["threshold"] = t
    n_fg = int(mask.sum())
    if n_fg == 0:
        raise ValueError(f"{name}: threshold {t:g} leaves no grain voxels (values span {lo}..{hi}); is there any solid in the scan?")
    if n_fg == mask.size:
        raise ValueError(f"{name}: threshold {t:g} leaves no background (values span {lo}..{hi}); the scan is all solid")

    next(it)
    if min_speck_voxels > 1:
        from skimage.morphology import remove_small_objects

        mask = remove_small_objects(mask, max_size=int(min_speck_voxels) - 1)
    if not mask.any():
        raise ValueError(f"{name}: nothing is left after removing specks under {min_speck_voxels} voxels")
    # the solid as scanned, for porosity (binary_fill_holes returns a new mask to split)
    solid = mask
    if fill_holes:
        mask = ndimage.binary_fill_holes(mask)
    report["solid_fraction"] = float(mask.mean())

    next(it)
    dist = _edt(mask)
    core = None
    if split_level > 0:
        deep = dist >= 3
        solid_grey = float(np.median(image[deep])) if deep.any() else t
        del deep
        report["solid_grey"] = solid_grey
        level = t + float(split_level) * (solid_grey - t)
        report["split_level_grey"] = level
        core = image > level
        del image
        core &= solid
        core = ndimage.binary_fill_holes(core) if fill_holes else core
        core &= mask
        del dist
        dist = _edt(core)
    if watershed:
        labels, seeds = _split(mask, dist, float(voxel_size), markers, float(h), min_distance, report, core,
                               int(peak_window))
        report["markers"] = float(seeds)
    else:
        labels = ndimage.label(mask)[0].astype(np.int32)

    next(it)
    merged = 0
    if watershed and merge:
        labels, merged = merge_regions(labels, dist, float(merge_ratio),
                                       None if merge_depth_ratio is None else float(merge_depth_ratio),
                                       None if merge_cut_fill is None else float(merge_cut_fill))
    report["merged"] = float(merged)
    if watershed and join_pieces:
        whole = _edt(mask) if core is not None else dist
        # core lies within the mask (core &= mask above): the split's solid
        labels, pieces = join_pieces_(labels, mask if core is None else core, whole,
                                      float(fragment_depth),
                                      float(fragment_share_max), split_dist=dist,
                                      depth_ratio=float(join_depth_ratio),
                                      relative_depth=None if join_relative_depth is None else float(join_relative_depth))
        del whole
        report["joined_pieces"] = float(pieces)

    next(it)
    for _ in it:
        pass
    labels, counts = _filter(labels, drop_border, 1, dist if (watershed and merge) else None, float(border_ratio))
    porosity = np.zeros(int(labels.max()) + 1)
    if fill_pores:
        porosity = _fill_pores(labels, solid)
    elif fill_holes:
        labels[~solid] = 0
    # without pore filling a grain's pores are void to it, not solid of another grain
    against = mask if fill_pores else solid
    if core is not None:
        # deep solid is taken from the whole mask's distance map (the split's is thinner by the
        # blur at every surface), but a face counts only where it is in the split's solid too: a
        # contact dimmed below split_level is not a cut through solid
        del dist
        dist = _edt(mask)
        against = against & core
        del core
    share = fragment_share(labels, against, dist, float(fragment_depth))
    del dist, against
    fragment = share > float(fragment_share_max)
    fragment[0] = False
    n = int(labels.max())
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    small = sizes < int(min_voxels)
    small[0] = False
    drop = small | (fragment if drop_fragments else False)
    keep = np.flatnonzero(~drop)
    lut = np.zeros(n + 1, dtype=np.int32)
    lut[keep] = np.arange(len(keep), dtype=np.int32)
    labels = lut[labels]
    report.update(counts)
    report["fragments"] = int(fragment.sum())
    report["dropped_fragments"] = int(fragment.sum()) if drop_fragments else 0
    report["dropped_small"] = int((small & ~(fragment if drop_fragments else False)).sum())
    report["grains"] = int(labels.max())
    table = grain_table(labels, voxel_size)
    table["porosity"] = porosity[keep[1:]]
    table["fragment_share"] = share[keep[1:]]
    table["fragment"] = fragment[keep[1:]]
    return SegmentResult(labels=labels, table=table, report=report)


def _edt(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance (voxels) of each solid voxel to the nearest void voxel, float32.

    The `edt` package (a PoreSpy dependency; exact, the same values as scipy's) instead of
    `scipy.ndimage.distance_transform_edt`: scipy builds an int32 feature transform of three times
    the volume, subtracts an index grid of the same size and squares it in float64, ~6 GiB of
    temporaries at 512³, which with the split's second and third transforms took the 512³ bench
    from 7.3 to 9.8 GiB; `edt` returns float32 with little more than its output.
    """
    import edt

    return edt.edt(mask, black_border=False, parallel=1)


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


def _snow_peaks(mask, dist, window=9):
    """Marker coordinates as PoreSpy's SNOW picks them (see the module docstring)."""
    from porespy.filters import trim_nearby_peaks

    # SNOW smooths the distance map by σ = 0.4 voxel so that voxel noise does not make peaks
    smooth = ndimage.gaussian_filter(dist, sigma=0.4, output=np.float32)
    # a cube window (separable, float32) where PoreSpy's find_peaks takes a ball on float64
    peaks = ndimage.maximum_filter(smooth, size=int(window)) == smooth
    peaks &= mask
    del smooth
    peaks = trim_nearby_peaks(peaks, dist)
    # a plateau peak is one marker
    seeds, count = ndimage.label(peaks, structure=np.ones((3, 3, 3)))
    depth = label_max(dist, seeds)[1:]
    return seeds.astype(np.int32, copy=False), count, depth


def _split(mask, dist, voxel_size, markers, h, min_distance, report, core=None, window=9):
    from skimage.segmentation import watershed

    where = mask if core is None else core

    if markers == "h_maxima":
        from skimage.morphology import h_maxima

        peaks = h_maxima(dist, h / voxel_size).astype(bool)
        seeds, count = ndimage.label(peaks & where)
        del peaks
    elif markers == "snow" or min_distance is None:
        seeds, count, depth = _snow_peaks(where, dist, window)
        report["marker_depth_median"] = float(np.median(depth) * voxel_size) if count else 0.0
    if markers == "peak_local_max":
        from skimage.feature import peak_local_max

        if min_distance is None:
            spacing = max(1, int(round(report["marker_depth_median"] / voxel_size)))
        else:
            spacing = max(1, int(round(float(min_distance) / voxel_size)))
        report["marker_spacing"] = float(spacing * voxel_size)
        coords = peak_local_max(dist, min_distance=spacing, labels=ndimage.label(where)[0], exclude_border=False)
        count = len(coords)
        seeds = np.zeros(mask.shape, dtype=np.int32)
        seeds[tuple(coords.T)] = np.arange(1, count + 1)
    np.negative(dist, out=dist)
    labels = watershed(dist, seeds, mask=mask).astype(np.int32, copy=False)
    np.negative(dist, out=dist)
    return labels, count


def _filter(labels, drop_border, min_voxels, dist=None, border_ratio=1.0):
    from skimage.segmentation import relabel_sequential

    n = int(labels.max())
    counts = np.bincount(labels.ravel(), minlength=n + 1)
    border = _border_labels(labels, n)
    found = counts[1:] > 0
    joined = joined_to(labels, dist, border, border_ratio) if (drop_border and dist is not None) else border
    drop = np.zeros(n + 1, dtype=bool)
    small = np.zeros(n + 1, dtype=bool)
    small[1:] = counts[1:] < min_voxels
    if drop_border:
        drop |= joined
    drop |= small
    drop[0] = False
    lut = np.where(drop, 0, np.arange(n + 1)).astype(np.int32)
    labels = lut[labels]
    labels = relabel_sequential(labels)[0].astype(np.int32, copy=False)
    report = {
        "grains_found": int(found.sum()),
        "dropped_border": int((joined[1:] & found).sum()) if drop_border else 0,
        "dropped_beside_border": int(((joined & ~border)[1:] & found).sum()) if drop_border else 0,
        "dropped_small": int((small[1:] & found & ~(joined[1:] if drop_border else False)).sum()),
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


def report_markdown(report: dict, units: str = "") -> str:
    """The segmentation report as Markdown: what the markers were chosen from and what was dropped."""
    u = f" {units}" if units else ""
    lines = ["## Segmentation", "", f"- threshold {report['threshold']:g}; solid fraction {report['solid_fraction']:.3f}"]
    if "split_level_grey" in report:
        lines.append(f"- split on the voxels brighter than {report['split_level_grey']:g} (solid's median grey "
                     f"{report['solid_grey']:g}): contacts dimmer than that open")
    if "markers" in report:
        line = f"- {int(report['markers'])} watershed markers"
        if "marker_depth_median" in report:
            line += f", median marker depth (distance to void) {report['marker_depth_median']:.4g}{u}"
        if "marker_spacing" in report:
            line += f", spacing {report['marker_spacing']:.4g}{u}"
        lines.append(line)
    lines += [
        f"- {int(report.get('merged', 0))} regions merged into a neighbour they were cut from",
    ]
    if "joined_pieces" in report:
        lines.append(f"- {int(report['joined_pieces'])} pieces (boundary against deep solid) joined to the neighbour they were cut from")
    lines += [
        f"- {report['grains_found']} grains found; dropped: {report['dropped_border']} at the border (whole: "
        f"{report.get('dropped_beside_border', 0)} of them pieces joined to a border region), "
        f"{report['dropped_fragments']} fragments ({report['fragments']} flagged), {report['dropped_small']} small",
        f"- **{report['grains']} grains kept**",
    ]
    return "\n".join(lines) + "\n"
