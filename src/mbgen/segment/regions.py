"""Region adjacency of a label volume: merging over-split grains, the fragment check, pore filling.

A marker-controlled watershed cuts a grain wherever its distance map has two maxima: along an
elongated or plate-like grain, around a shell, through a pore. What tells such a cut from a real
contact between two grains is the distance map on the cut itself (its saddle): a contact between
two grains is a neck, much thinner than either grain, while a cut through one grain runs where the
grain is about as thick as at its thickest. So neighbours are merged, most saddle-like cut first,
while the cut's depth is at least `ratio` × the thinner region's depth (region depth = its
distance-map maximum). The ratio is dimensionless, so no grain size is needed; it is the relative
form of the h-maxima "dynamics" criterion (Kong & Fonseca 2018 refine markers per region by the
same comparison of a saddle with the peaks beside it). A thin curved wall defeats the per-cut test
(its tiles' cuts lie below any ratio that keeps two walls in contact apart); `join_pieces` judges a
region by its whole boundary instead, as the fragment check does.

The adjacency is computed from face-neighbour pairs with NumPy (no region-adjacency library is
among the dependencies: skimage.graph's RAG builds a Python object per voxel pair, far too slow at
512³; spam's label tools need spam's compiled extension and a GMSH/SimpleITK stack).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["adjacency", "fill_pores", "fragment_share", "join_pieces", "joined_to", "label_max", "merge_regions"]


def label_max(values: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Largest of `values` (≥ 0) per label, index 0 included.

    One bounding box per label (``find_objects``) rather than ``scipy.ndimage.maximum``, which
    argsorts the whole volume, or ``np.maximum.at`` (5 and 3 of the 23 seconds of a 128³ run).
    """
    peak = np.zeros(int(labels.max()) + 1, dtype=np.float64)
    for lab, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is not None:
            peak[lab] = values[sl][labels[sl] == lab].max()
    return peak


def _face_slices(ndim: int, both: bool = False):
    """(here, there) index tuples of every pair of face-adjacent voxels, one axis at a time:
    `a[here]` and `a[there]` are the two voxels of each face. With `both`, each axis also gives
    the pair reversed, so every voxel of a face is once on the `here` side."""
    for axis in range(ndim):
        lo = [slice(None)] * ndim
        hi = [slice(None)] * ndim
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        yield tuple(lo), tuple(hi)
        if both:
            yield tuple(hi), tuple(lo)


def adjacency(labels: np.ndarray, dist: np.ndarray, fill: bool = False):
    """Face-adjacent label pairs, each with its interface size and saddle depth (and its fill).

    Parameters
    ----------
    labels : ndarray of int, shape (n0, n1, n2)
        0 = background.
    dist : ndarray of float, same shape
        The solid's distance map.
    fill : bool
        Also return each interface's mean depth over its saddle.

    Returns
    -------
    pairs : ndarray of int64, shape (m, 2)
        Label pairs (a < b) that share at least one voxel face.
    faces : ndarray of int64, shape (m,)
        Voxel faces they share.
    saddle : ndarray of float32, shape (m,)
        Largest distance value along the interface (the lower of the two voxels of each face).
    fill : ndarray of float64, shape (m,), only with ``fill=True``
        Mean of that value over the interface's faces, over the saddle (0 where the saddle is 0).
    """
    n = int(labels.max())
    keys, depth = [], []
    for lo, hi in _face_slices(labels.ndim):
        a, b = labels[lo], labels[hi]
        cut = (a != b) & (a > 0) & (b > 0)
        la, lb = a[cut].astype(np.int64), b[cut].astype(np.int64)
        keys.append(np.minimum(la, lb) * (n + 1) + np.maximum(la, lb))
        depth.append(np.minimum(dist[lo][cut], dist[hi][cut]).astype(np.float32))
        del a, b, cut, la, lb
    keys, depth = np.concatenate(keys), np.concatenate(depth)
    if keys.size == 0:
        empty = (np.zeros((0, 2), np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))
        return empty + ((np.zeros(0),) if fill else ())
    order = np.argsort(keys, kind="stable")
    keys, depth = keys[order], depth[order]
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    uniq = keys[starts]
    faces = np.diff(np.r_[starts, keys.size])
    saddle = np.maximum.reduceat(depth, starts)
    pairs = np.stack([uniq // (n + 1), uniq % (n + 1)], axis=1)
    if not fill:
        return pairs, faces, saddle
    total = np.add.reduceat(depth.astype(np.float64), starts)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(saddle > 0, total / faces / np.maximum(saddle, 1e-30), 0.0)
    return pairs, faces, saddle, share


def merge_regions(labels: np.ndarray, dist: np.ndarray, ratio: float,
                  depth_ratio: float | None = None, cut_fill: float | None = None) -> tuple[np.ndarray, int]:
    """Merge neighbours whose shared cut is nearly as deep as the thinner of them (see module doc).

    Parameters
    ----------
    labels : ndarray of int32
        Watershed regions, 0 = background; relabelled in place.
    dist : ndarray of float
        The solid's distance map (any length unit; only ratios are used).
    ratio : float
        Merge when saddle ≥ ratio × min(depth of the two regions); > 1 never merges.
    depth_ratio : float or None
        Never merge two groups one of which is more than this many times as deep as the other:
        the test compares the cut with the thinner side only, so the tiles of a thin wall lying on
        a thick grain through a contact too bright to open (a cut as deep as the wall) would
        otherwise merge into the grain (a wall 2.4 voxels deep into a closed shell 28 deep, shells
        seed 5); None: no guard.
    cut_fill : float or None
        Never merge across a cut whose mean depth (over its faces) is below this share of its
        saddle. A cut through one grain's solid is solid all across: its depth rises from the
        surface to the saddle and falls again (mean about 1/2 of the saddle across a slab, 1/3
        across a ball's disc, a little less with the blurred rim outside the split's solid). A
        contact between two grains whose surfaces are fused at one spot, too bright there to open,
        has a deep saddle at that spot but lies in the dimmed gap (depth 0) everywhere else, so its
        mean is a small share of its saddle (two shells face to face, held-out shell seeds 6 and 7:
        0.09–0.13, against ≥ 0.22 for 99 % of the cuts within one grain of any kind; shell seeds 0–8,
        rods, plates, Ottawa seeds 0–2; experiments/segment/README.md). None: no such test.

    Returns
    -------
    labels : ndarray of int32
        Merged regions (labels of the merged groups, not sequential).
    merged : int
        Regions absorbed into a neighbour.
    """
    n = int(labels.max())
    if n < 2:
        return labels, 0
    pairs, _, saddle, fill = adjacency(labels, dist, fill=True)
    if cut_fill is not None:
        # a contact fused at a spot is no cut through a grain (see `cut_fill`)
        keep = fill >= float(cut_fill)
        pairs, saddle = pairs[keep], saddle[keep]
    peak = label_max(dist, labels)
    parent = np.arange(n + 1)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    merged = 0
    # deepest cuts first, as a flooding would remove them; a group's depth is its deepest member's
    for k in np.argsort(-saddle, kind="stable"):
        ra, rb = root(pairs[k, 0]), root(pairs[k, 1])
        if ra == rb:
            continue
        lo, hi = min(peak[ra], peak[rb]), max(peak[ra], peak[rb])
        if depth_ratio is not None and hi > depth_ratio * lo:
            continue
        if saddle[k] >= ratio * lo:
            keep, gone = (ra, rb) if peak[ra] >= peak[rb] else (rb, ra)
            parent[gone] = keep
            merged += 1
    lut = np.array([root(i) for i in range(n + 1)], dtype=np.int32)
    lut[0] = 0
    return lut[labels], merged


def fragment_share(labels: np.ndarray, solid: np.ndarray, dist: np.ndarray, depth: float) -> np.ndarray:
    """Per label, the share of its boundary faces that lie against deep solid of another region.

    A whole grain is bounded by void, except at contacts, which are necks near void; a piece of a
    grain cut by the segmentation (or a piece kept beside a dropped border grain) has a cut face
    inside solid, far from void.

    Parameters
    ----------
    labels : ndarray of int, shape (n0, n1, n2)
        Grains, 0 = not a grain (void, or solid of dropped regions).
    solid : ndarray of bool, same shape
        A face counts as a cut only where the voxels on both sides are solid (with a split level,
        the split's solid: a contact dimmed below it is no cut even beside deep solid).
    dist : ndarray of float, same shape
        The solid's distance map in voxels.
    depth : float
        Solid at least this many voxels from void counts as deep.

    Returns
    -------
    ndarray of float64, shape (labels.max() + 1,)
        Share in [0, 1] (index 0 unused).
    """
    n = int(labels.max())
    boundary = np.zeros(n + 1, dtype=np.int64)
    deep = np.zeros(n + 1, dtype=np.int64)
    for here, there in _face_slices(labels.ndim, both=True):
        a, b = labels[here], labels[there]
        face = (a > 0) & (a != b)
        boundary += np.bincount(a[face], minlength=n + 1)
        face &= solid[here] & solid[there] & (dist[there] >= depth)
        deep += np.bincount(a[face], minlength=n + 1)
        del a, b, face
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(boundary > 0, deep / np.maximum(boundary, 1), 0.0)


def fill_pores(labels: np.ndarray, solid: np.ndarray) -> np.ndarray:
    """Give each grain the voids it alone encloses, and return each grain's intra-particle porosity.

    Parameters
    ----------
    labels : ndarray of int32, shape (n0, n1, n2)
        Sequential grain labels; an enclosed void that borders a single grain is set to its label,
        in place (voids held between several grains stay void).
    solid : ndarray of bool, same shape
        The thresholded solid before any hole filling (pores are what it lacks inside a grain).

    Returns
    -------
    ndarray of float64, shape (labels.max() + 1,)
        Pore voxels / (solid + pore voxels) per grain (index 0 unused).
    """
    n = int(labels.max())
    grains = labels > 0
    holes = ndimage.binary_fill_holes(grains)
    holes &= ~grains
    del grains
    if holes.any():
        pockets, count = ndimage.label(holes)
        del holes
        for k, sl in enumerate(ndimage.find_objects(pockets), start=1):
            grown = tuple(slice(max(s.start - 1, 0), s.stop + 1) for s in sl)
            pocket = pockets[grown] == k
            rim = labels[grown][ndimage.binary_dilation(pocket) & ~pocket]
            owners = np.unique(rim[rim > 0])
            if len(owners) == 1:
                labels[grown][pocket] = owners[0]
    total = np.bincount(labels.ravel(), minlength=n + 1)
    pores = np.bincount(labels[~solid].ravel(), minlength=n + 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        porosity = np.where(total > 0, pores / np.maximum(total, 1), 0.0)
    porosity[0] = 0.0
    return porosity


def joined_to(labels: np.ndarray, dist: np.ndarray, start: np.ndarray, ratio: float) -> np.ndarray:
    """Labels reachable from `start` through cuts at least `ratio` as deep as the thinner side.

    With `start` the regions touching the volume's faces, these are the regions a border grain may
    have been split into (cuts below the merge ratio but deeper than a contact neck is likely to
    be), so that no piece of a grain cut by the field of view is kept.

    Parameters
    ----------
    labels : ndarray of int
    dist : ndarray of float
    start : ndarray of bool, shape (labels.max() + 1,)
    ratio : float

    Returns
    -------
    ndarray of bool, shape (labels.max() + 1,)
        `start` and every region joined to it.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = int(labels.max())
    reach = start.copy()
    if n < 2 or not start.any():
        return reach
    pairs, _, saddle = adjacency(labels, dist)
    peak = label_max(dist, labels)
    deep = saddle >= ratio * np.minimum(peak[pairs[:, 0]], peak[pairs[:, 1]])
    a, b = pairs[deep, 0], pairs[deep, 1]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n + 1, n + 1))
    _, comp = connected_components(graph, directed=False)
    reach |= np.isin(comp, comp[start])
    reach[0] = False
    return reach



def join_pieces(labels: np.ndarray, solid: np.ndarray, dist: np.ndarray, depth: float, share_max: float,
                split_dist: np.ndarray | None = None, depth_ratio: float = 2.0,
                relative_depth: float | None = None) -> tuple[np.ndarray, int]:
    """Join each region that is a piece of a grain to the neighbour it is cut from, judged per region.

    The saddle test of `merge_regions` looks at one cut at a time, and a thin curved wall (a
    shell) is cut by the watershed into tiles whose cuts lie below the merge ratio. What marks
    a tile is its boundary as a whole: a whole grain is bounded by void (or by a contact dimmed
    out of `solid`), a tile by deep solid of its neighbours, as in the fragment check
    (`fragment_share`). So every region with more than `share_max` of its boundary faces against
    deep solid of other regions is joined to the neighbour across most of those faces, the
    shares of the joined groups are recounted, and so on until no group is a piece (or none can
    join). A piece joins no neighbour more than `depth_ratio` times as thick or as thin as itself
    (the deepest value of `split_dist` in each): a thin wall lying on a thick grain, through a
    contact too bright to open, is no tile of that grain, nor the grain a piece of the wall,
    while the tiles of one wall are about equally thick. A piece left without a neighbour to
    join stays as it is (the fragment check drops it).

    The face counts are taken once from the volume; joining works on the region graph.

    Parameters
    ----------
    labels : ndarray of int32
        Regions after `merge_regions`, 0 = background.
    solid : ndarray of bool
        Where a face can be a cut (both sides in it): the split's solid.
    dist : ndarray of float
        The whole mask's distance map in voxels (deep solid: ≥ `depth`).
    depth, share_max : float
        As in `fragment_share` (the fragment check's values).
    split_dist : ndarray of float, optional
        The distance map the split worked on (a region's thickness is its largest value there);
        default `dist`.
    depth_ratio : float
        A piece joins only neighbours at most this many times as thick, or as thin, as itself.
    relative_depth : float or None
        Solid of a neighbour counts as deep from min(`depth`, relative_depth × that neighbour's
        largest `dist`) voxels: a wall only a little over 2 × `depth` thick has deep solid only
        along its middle, so a cut across it is mostly "shallow" and its tiles' shares stay under
        `share_max` however large the cut; None: `depth` alone (the fragment check's test).

    Returns
    -------
    labels : ndarray of int32
        Joined regions (not sequential).
    joined : int
        Regions joined to a neighbour.
    """
    n = int(labels.max())
    if n < 2:
        return labels, 0
    boundary = np.zeros(n + 1, dtype=np.int64)
    faces, deep = [], []
    if relative_depth is not None:
        floor = np.minimum(float(depth), float(relative_depth) * label_max(dist, labels)).astype(np.float32)
    for here, there in _face_slices(labels.ndim, both=True):
        a, b = labels[here], labels[there]
        face = (a > 0) & (a != b)
        boundary += np.bincount(a[face], minlength=n + 1)
        face &= b > 0
        faces.append(a[face].astype(np.int64) * (n + 1) + b[face])
        face &= solid[here] & solid[there]
        if relative_depth is None:
            face &= dist[there] >= depth
        else:
            # on the candidate faces only (a per-voxel floor would be another volume of float32)
            face[face] = dist[there][face] >= floor[b[face]]
        deep.append(a[face].astype(np.int64) * (n + 1) + b[face])
        del a, b, face
    pair, count = np.unique(np.concatenate(faces), return_counts=True)
    del faces
    deep_pair, deep_count = np.unique(np.concatenate(deep), return_counts=True)
    del deep
    pa, pb = pair // (n + 1), pair % (n + 1)
    da, db = deep_pair // (n + 1), deep_pair % (n + 1)
    thick = label_max(dist if split_dist is None else split_dist, labels)
    group = np.arange(n + 1)
    stuck = np.zeros(n + 1, dtype=bool)
    joined = 0
    while True:
        ga, gb = group[pa], group[pb]
        inner = np.bincount(ga[ga == gb], weights=count[ga == gb], minlength=n + 1)
        bound = np.bincount(group, weights=boundary, minlength=n + 1) - inner
        ea, eb = group[da], group[db]
        out = ea != eb
        across = np.bincount(ea[out], weights=deep_count[out], minlength=n + 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(bound > 0, across / np.maximum(bound, 1), 0.0)
        share[0] = 0.0
        piece = np.flatnonzero((share > share_max) & ~stuck)
        if piece.size == 0:
            break
        gthick = np.zeros(n + 1)
        np.maximum.at(gthick, group, thick)
        moved = False
        for g in piece:
            mine = out & (ea == g)
            to = np.bincount(eb[mine], weights=deep_count[mine], minlength=n + 1)
            to[(gthick > depth_ratio * gthick[g]) | (depth_ratio * gthick < gthick[g])] = 0
            if not to.any():
                stuck[g] = True
                continue
            target = int(group[int(np.argmax(to))])
            if target == group[g]:
                continue
            group[group == group[g]] = target
            stuck[target] = False
            joined += 1
            moved = True
        if not moved:
            break
    lut = group.astype(np.int32)
    lut[0] = 0
    return lut[labels], joined
