"""Segmentation: recovery on a synthetic packed volume, the real snow scan, readers and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import tifffile

from mbgen.io.volumes import read_volume
from mbgen.segment import match_labels, segment_volume
from mbgen.synth.volume import make_volume

VOXEL = 20.0  # µm: Ottawa grains ≈ 25 voxels across, so ~20 fit in 80³


@pytest.fixture(scope="module")
def packed():
    return make_volume("ottawa", 30, seed=5, shape=[80, 80, 80], voxel_size=VOXEL, margin=3)


def test_recovers_synthetic_grains(packed):
    vol, truth, info = packed
    assert info["count"] >= 12
    res = segment_volume(vol, voxel_size=VOXEL, denoise="gaussian", markers="peak_local_max",
                         min_distance=9 * VOXEL, min_voxels=100)
    iou = match_labels(truth, res.labels)
    # the bar: >= 95 % of the grains at IoU >= 0.9 (grains stay 3 voxels off the faces, beyond the blur)
    assert (iou >= 0.9).mean() >= 0.95, np.sort(iou)
    assert res.report["grains"] == len(res.table) and res.table.voxels.min() >= 100
    assert not res.table.touches_border.any()


def test_border_and_small_grains_are_dropped_and_counted(packed):
    vol, truth, _ = packed
    cut = vol[:, :, 20:]  # a field of view that cuts grains
    opts = dict(voxel_size=VOXEL, denoise="gaussian", drop_fragments=False)
    keep = segment_volume(cut, drop_border=False, min_voxels=1, **opts)
    drop = segment_volume(cut, drop_border=True, min_voxels=1, **opts)
    cut_by_face = drop.report["dropped_border"] - drop.report["dropped_beside_border"]
    assert keep.table.touches_border.sum() == cut_by_face > 0
    assert drop.report["grains"] == keep.report["grains"] - drop.report["dropped_border"]
    big = segment_volume(cut, drop_border=False, min_voxels=3000, **opts)
    assert big.report["dropped_small"] == int((keep.table.voxels < 3000).sum())


def test_snow_scan_gives_plausible_table(shared_data):
    """The real 100³ snow scan (spam's test data): grains are ~10-20 voxels across by eye.

    Bounds: ~57 % of the volume is ice after Otsu; with grains of 8-20 voxels in diameter
    (270-4,200 voxels each) that is 130-2,000 grains, most of them cut by the faces of so
    small a field of view (and dropped whole, with the pieces joined to them), so the kept
    interior grains number tens to a few hundred. The defaults need no grain size.
    """
    vol = read_volume(shared_data / "xrct" / "snow.tif")
    assert vol.shape == (100, 100, 100) and vol.dtype == np.uint16
    res = segment_volume(vol, voxel_size=1.0, denoise="gaussian")
    t = res.table
    assert 0.4 < res.report["solid_fraction"] < 0.75
    assert 30 <= len(t) <= 400
    assert res.report["dropped_border"] > 0 and not t.touches_border.any() and not t.fragment.any()
    assert 8 <= t.equivalent_diameter.median() <= 20
    # no giant under-segmented blob: the largest grain is a small part of the ice
    assert t.voxels.max() < 0.05 * res.report["solid_fraction"] * vol.size


def test_readers_round_trip(tmp_path, packed):
    vol = packed[0][:8]
    tifffile.imwrite(tmp_path / "stack.tif", vol)
    np.testing.assert_array_equal(read_volume(tmp_path / "stack.tif"), vol)
    (tmp_path / "slices").mkdir()
    for i, s in enumerate(vol):
        tifffile.imwrite(tmp_path / "slices" / f"s{i:03d}.tif", s)
    np.testing.assert_array_equal(read_volume(tmp_path / "slices"), vol)
    np.save(tmp_path / "v.npy", vol)
    np.testing.assert_array_equal(read_volume(tmp_path / "v.npy"), vol)
    vol.astype("<u2").tofile(tmp_path / "v.raw")
    np.testing.assert_array_equal(read_volume(tmp_path / "v.raw", raw_shape=vol.shape, raw_dtype="<u2"), vol)
    from scipy.io import savemat

    savemat(tmp_path / "v.mat", {"scan": vol})
    np.testing.assert_array_equal(read_volume(tmp_path / "v.mat"), vol)


def test_bad_volumes_raise_naming_the_file(tmp_path):
    z = np.zeros((10, 10, 10), np.uint16)
    with pytest.raises(ValueError, match="const.npy: volume is constant"):
        np.save(tmp_path / "const.npy", z)
        segment_volume(read_volume(tmp_path / "const.npy"), name=str(tmp_path / "const.npy"))
    with pytest.raises(ValueError, match="empty.npy: volume is empty"):
        np.save(tmp_path / "empty.npy", np.zeros((0, 4, 4), np.uint16))
        read_volume(tmp_path / "empty.npy")
    f = np.random.default_rng(0).random((10, 10, 10)).astype(np.float32)
    f[3, 4, 5] = np.nan
    np.save(tmp_path / "nan.npy", f)
    with pytest.raises(ValueError, match="nan.npy: volume has 1 NaN"):
        read_volume(tmp_path / "nan.npy")
    z.tofile(tmp_path / "v.raw")
    with pytest.raises(ValueError, match=r"v.raw: file has 2000 bytes but shape \(10, 10, 20\)"):
        read_volume(tmp_path / "v.raw", raw_shape=(10, 10, 20), raw_dtype="<u2")
    with pytest.raises(ValueError, match=r"v.raw: file has 2000 bytes .* float64 needs 8000"):
        read_volume(tmp_path / "v.raw", raw_shape=(10, 10, 10), raw_dtype="<f8")
    with pytest.raises(ValueError, match="v.raw: a raw volume needs its shape and dtype"):
        read_volume(tmp_path / "v.raw")
    (tmp_path / "sl").mkdir()
    tifffile.imwrite(tmp_path / "sl" / "a.tif", np.zeros((8, 8), np.uint16))
    tifffile.imwrite(tmp_path / "sl" / "b.tif", np.zeros((8, 9), np.uint16))
    with pytest.raises(ValueError, match=r"b.tif: slice has shape \(8, 9\)"):
        read_volume(tmp_path / "sl")
    g = np.zeros((20, 20, 20), np.uint16)
    g[5:15, 5:15, 5:15] = 1000
    with pytest.raises(ValueError, match="scan.tif: threshold 5000 leaves no grain voxels"):
        segment_volume(g, threshold=5000, name="scan.tif")


def test_stage_failure_leaves_no_output(make_cfg, tmp_path):
    from mbgen.pipeline import run_stage

    np.save(tmp_path / "flat.npy", np.full((12, 12, 12), 7, np.uint16))
    cfg = make_cfg("data.source=volume", f"data.path={tmp_path / 'flat.npy'}")
    with pytest.raises(ValueError, match="flat.npy: volume is constant"):
        run_stage(cfg, tmp_path / "run", "segment")
    assert not any((tmp_path / "run" / "segment").iterdir())


def test_stage_synthetic_and_volume(make_cfg, tmp_path, packed):
    from mbgen.io.grains import GrainSet
    from mbgen.pipeline import run_stage

    m = run_stage(make_cfg("data.count=3"), tmp_path / "a", "segment")
    gs = GrainSet.load(tmp_path / "a" / "segment" / "grains.npz")
    assert m["grains"] == 3 and len(gs) == 3 and gs.units == "um"
    assert all(g.mesh.is_watertight and len(g.points) > 500 for g in gs)

    np.save(tmp_path / "scan.npy", packed[0])
    cfg = make_cfg("data.source=volume", f"data.path={tmp_path / 'scan.npy'}", f"data.voxel_size={VOXEL}",
                   f"segment.min_distance={8 * VOXEL}")
    m = run_stage(cfg, tmp_path / "b", "segment")
    out = tmp_path / "b" / "segment"
    labels = np.load(out / "labels.npy")
    import pandas as pd

    table = pd.read_csv(out / "grains.csv")
    assert labels.max() == len(table) == m["grains"] == len(GrainSet.load(out / "grains.npz"))


def _grey(solid):
    """A noiseless scan of a solid: grains bright on a dark background."""
    return np.where(solid, 30000, 10000).astype(np.uint16)


def _grid(shape):
    return np.stack(np.meshgrid(*[np.arange(n, dtype=float) for n in shape], indexing="ij"), axis=-1)


def test_dumbbell_of_two_touching_spheres_gives_two_grains():
    x = _grid((64, 40, 40))
    r = 10.0
    a = np.linalg.norm(x - (21.0, 20, 20), axis=-1) < r
    b = np.linalg.norm(x - (40.0, 20, 20), axis=-1) < r  # centres 1.9 r apart: a neck of radius 0.44 r
    res = segment_volume(_grey(a | b), min_voxels=50)
    assert res.report["grains"] == 2, res.report
    sizes = sorted(res.table.voxels)
    assert abs(sizes[0] - sizes[1]) < 0.05 * sizes[1]


def test_long_rod_gives_one_grain():
    x = _grid((72, 24, 24))
    along = np.clip(x[..., 0], 12, 60)
    # a bumpy rod, 12 to 14 voxels thick, 6 times as long (necks of 0.88 of the bulges; merge_ratio 0.8 merges)
    radius = 6.5 + 0.4 * np.cos(2 * np.pi * x[..., 0] / 16)
    rod = np.sqrt((x[..., 0] - along) ** 2 + (x[..., 1] - 12) ** 2 + (x[..., 2] - 12) ** 2) < radius
    res = segment_volume(_grey(rod), min_voxels=50)
    assert res.report["markers"] > 1  # each bulge gives a watershed marker ...
    assert res.report["grains"] == 1, res.report  # ... whose regions are merged back
    assert res.table.voxels[0] == rod.sum()


def test_hollow_sphere_gives_one_grain_with_its_porosity():
    x = _grid((40, 40, 40))
    d = np.linalg.norm(x - 19.5, axis=-1)
    shell = (d < 15) & (d >= 9)
    res = segment_volume(_grey(shell), min_voxels=50)
    assert res.report["grains"] == 1, res.report
    t = res.table.iloc[0]
    assert t.voxels == int((d < 15).sum())  # the surface is the outer one
    assert t.porosity == pytest.approx(1 - shell.sum() / (d < 15).sum(), abs=1e-9)
    solid_only = segment_volume(_grey(shell), min_voxels=50, fill_pores=False)
    assert solid_only.table.voxels[0] == shell.sum() and solid_only.table.porosity[0] == 0


def test_grain_cut_by_the_border_is_dropped_whole():
    x = _grid((64, 48, 48))
    # a bumpy rod leaving through the face x = 0 (it splits into several regions) beside a whole ball
    along = np.clip(x[..., 0], -10, 30)
    radius = 9 + 0.6 * np.cos(2 * np.pi * x[..., 0] / 20)
    rod = np.sqrt((x[..., 0] - along) ** 2 + (x[..., 1] - 11) ** 2 + (x[..., 2] - 11) ** 2) < radius
    ball = np.linalg.norm(x - (44.0, 34, 34), axis=-1) < 9
    res = segment_volume(_grey(rod | ball), min_voxels=50)
    assert res.report["grains"] == 1 and res.report["dropped_border"] == 1, res.report
    assert res.table.voxels[0] == ball.sum()
    # a cut too shallow to merge (merge_ratio 0.95): join_pieces (default) gives the inner piece to
    # the border piece, which is dropped with it ...
    joined = segment_volume(_grey(rod | ball), min_voxels=50, merge_ratio=0.95)
    assert joined.report["grains"] == 1 and joined.report["joined_pieces"] >= 1, joined.report
    # ... and without the join, the border ratio still drops it beside the border piece
    pieces = segment_volume(_grey(rod | ball), min_voxels=50, merge_ratio=0.95, join_pieces=False)
    assert pieces.report["grains"] == 1 and pieces.report["dropped_beside_border"] >= 1, pieces.report
    # ... which otherwise is kept, though flagged: its cut face lies in deep solid
    kept = segment_volume(_grey(rod | ball), min_voxels=50, merge_ratio=0.95, border_ratio=0.95,
                          fragment_share_max=0.03, drop_fragments=False, join_pieces=False)
    assert kept.report["grains"] == 2 and kept.report["fragments"] == 1 and kept.table.fragment.sum() == 1


def test_all_solid_scan_raises_naming_the_file():
    v = np.random.default_rng(0).integers(20000, 30000, (12, 12, 12)).astype(np.uint16)
    with pytest.raises(ValueError, match="solid.tif: threshold 1000 leaves no background .* all solid"):
        segment_volume(v, threshold=1000, name="solid.tif")
    with pytest.raises(ValueError, match="void.tif: threshold 40000 leaves no grain voxels"):
        segment_volume(v, threshold=40000, name="void.tif")


def test_binary_mask_given_as_labels_warns(tmp_path):
    from mbgen.io.grains import load_grains

    mask = np.zeros((24, 24, 24), np.uint8)
    mask[4:20, 4:20, 4:20] = 1
    np.save(tmp_path / "mask.npy", mask)
    with pytest.warns(UserWarning, match=r"mask.npy: .* looks like a binary mask .* data.source=volume"):
        load_grains(tmp_path / "mask.npy")


def _plate_pair():
    """Two plates 8 voxels thick lying flat on each other: the plane between them is dimmed by the
    partial volume of the gap between their surfaces, but stays well above the threshold."""
    x = _grid((40, 44, 44))
    disc = np.hypot(x[..., 1] - 21.5, x[..., 2] - 21.5) < 16
    lower = disc & (x[..., 0] >= 12) & (x[..., 0] < 20)
    upper = disc & (x[..., 0] >= 21) & (x[..., 0] < 29)
    scan = _grey(lower | upper)
    contact = disc & (x[..., 0] == 20)
    scan[contact] = 24000
    return x, scan, lower, upper, contact


def test_plates_face_to_face_with_a_dim_contact_give_two_grains():
    x, scan, lower, upper, contact = _plate_pair()
    res = segment_volume(scan, min_voxels=50)
    assert res.report["grains"] == 2, res.report
    # every voxel of the mask is labelled, the contact plane going to one side or split between them
    assert res.table.voxels.sum() == (lower | upper | contact).sum()
    assert abs(res.table.voxels[0] - res.table.voxels[1]) <= contact.sum()
    # split on the whole mask, the pair is one slab 17 voxels thick, its ridge on the contact
    fused = segment_volume(scan, min_voxels=50, split_level=0)
    assert fused.report["grains"] == 1, fused.report


def test_report_says_where_it_split():
    from mbgen.segment.steps import report_markdown

    x = _grid((40, 40, 40))
    res = segment_volume(_grey(np.linalg.norm(x - 19.5, axis=-1) < 12), min_voxels=50)
    # the solid's grey is 30000 and the Otsu threshold lies between the two levels
    assert res.report["solid_grey"] == 30000
    t = res.report["threshold"]
    assert res.report["split_level_grey"] == pytest.approx(t + 0.8 * (30000 - t))
    assert "split on the voxels brighter than" in report_markdown(res.report)


def _bumpy_cap(x, centre, radius=24.0, thickness=7.0):
    """An open hemispherical shell whose wall is 5 to 9 voxels thick (bumps of 4 periods)."""
    v = x - centre
    d = np.linalg.norm(v, axis=-1)
    az = np.arctan2(v[..., 1], v[..., 2])
    el = np.arccos(np.clip(v[..., 0] / np.maximum(d, 1e-9), -1, 1))
    wall = thickness + 2.0 * np.cos(4 * az) * np.cos(4 * el)
    return (d < radius) & (d >= radius - wall) & (v[..., 0] > 0)


def test_thin_curved_wall_is_one_grain_with_join_pieces():
    x = _grid((60, 60, 60))
    cap = _bumpy_cap(x, 29.5)
    # the watershed cuts the wall into tiles whose cuts each lie below merge_ratio; each tile's
    # boundary lies against deep solid of the next, so the fragment check drops them all ...
    cut = segment_volume(_grey(cap), min_voxels=50, join_pieces=False, peak_window=9)
    assert cut.report["grains"] == 0 and cut.report["fragments"] >= 4, cut.report
    # ... and joining the pieces gives the wall back whole
    whole = segment_volume(_grey(cap), min_voxels=50, join_pieces=True)
    assert whole.report["grains"] == 1 and whole.report["joined_pieces"] >= 4, whole.report
    assert whole.table.voxels[0] == cap.sum()
    # lying on a ball, the wall and the ball stay two grains
    x = _grid((86, 60, 60))
    ball = np.linalg.norm(x - (29.5 + 24 + 13, 29.5, 29.5), axis=-1) < 13
    pair = segment_volume(_grey(_bumpy_cap(x, 29.5) | ball), min_voxels=50, join_pieces=True)
    assert pair.report["grains"] == 2, pair.report
    assert sorted(pair.table.voxels)[0] == pytest.approx(ball.sum(), rel=0.05)


def test_join_pieces_never_joins_a_thin_piece_to_a_thick_neighbour():
    from mbgen.segment.regions import join_pieces

    labels = np.zeros((30, 20, 20), np.int32)
    labels[2:22, 2:18, 2:18] = 1  # a thick block
    labels[22:26, 2:18, 2:18] = 2  # a thin slab on it, joined through solid on its whole face
    solid = labels > 0
    deep = np.where(solid, 5.0, 0.0).astype(np.float32)  # every solid voxel deep: the face is a cut
    thick = np.where(labels == 1, 8.0, np.where(labels == 2, 2.0, 0.0)).astype(np.float32)
    kept, n = join_pieces(labels.copy(), solid, deep, 3.0, 0.05, split_dist=thick, depth_ratio=2.0)
    assert n == 0 and set(np.unique(kept)) == {0, 1, 2}
    joined, n = join_pieces(labels.copy(), solid, deep, 3.0, 0.05, split_dist=thick, depth_ratio=5.0)
    assert n == 1 and len(np.unique(joined)) == 2 and (joined[solid] == joined[5, 5, 5]).all()


def test_peak_window_sets_the_marker_count_and_is_checked():
    x = _grid((60, 60, 60))
    cap = _grey(_bumpy_cap(x, 29.5))
    # a smaller window finds more maxima on the wall's bumps (24 with 3 voxels, 12 with 9, 8 with 15)
    counts = [segment_volume(cap, min_voxels=50, peak_window=w).report["markers"] for w in (3, 9, 15)]
    assert counts[0] > counts[1] > counts[2], counts
    with pytest.raises(ValueError, match="cap.tif: peak_window must be >= 1"):
        segment_volume(cap, peak_window=0, name="cap.tif")


def test_merge_never_takes_a_thin_wall_into_a_thick_grain():
    from mbgen.segment.regions import merge_regions

    labels = np.zeros((30, 20, 20), np.int32)
    labels[2:22, 2:18, 2:18] = 1  # a thick block, 8 deep
    labels[22:26, 2:18, 2:18] = 2  # a thin slab on it, 2 deep, its cut as deep as the slab
    dist = np.where(labels == 1, 8.0, np.where(labels == 2, 2.0, 0.0)).astype(np.float32)
    merged, n = merge_regions(labels.copy(), dist, 0.8)
    assert n == 1 and len(np.unique(merged)) == 2
    kept, n = merge_regions(labels.copy(), dist, 0.8, depth_ratio=2.0)
    assert n == 0 and set(np.unique(kept)) == {0, 1, 2}
    # alike in depth, the guard lets the merge be
    alike = np.where(labels > 0, 2.0, 0.0).astype(np.float32)
    assert merge_regions(labels.copy(), alike, 0.8, depth_ratio=2.0)[1] == 1


def test_join_sees_the_tiles_of_a_wall_thinner_than_twice_the_fragment_depth():
    from scipy import ndimage

    from mbgen.segment.regions import join_pieces

    # a wall 4 voxels thick (distance to void 1, 2, 2, 1) cut across into two tiles: no voxel is 3
    # from void, so by the fragment depth alone neither tile has a face against deep solid
    labels = np.zeros((8, 34, 34), np.int32)
    labels[2:6, 2:32, 2:17] = 1
    labels[2:6, 2:32, 17:32] = 2
    solid = labels > 0
    dist = ndimage.distance_transform_edt(solid).astype(np.float32)
    kept, n = join_pieces(labels.copy(), solid, dist, 3.0, 0.02)
    assert n == 0 and set(np.unique(kept)) == {0, 1, 2}
    # from 0.6 of the neighbour's depth (1.2 voxels) the middle of the cut is deep: 56 of the
    # tile's 1,260 boundary faces, 4.4 %
    joined, n = join_pieces(labels.copy(), solid, dist, 3.0, 0.02, relative_depth=0.6)
    assert n == 1 and len(np.unique(joined)) == 2
    assert join_pieces(labels.copy(), solid, dist, 3.0, 0.05, relative_depth=0.6)[1] == 0


def test_new_merge_and_join_options_are_checked():
    v = _grey(np.linalg.norm(_grid((20, 20, 20)) - 9.5, axis=-1) < 6)
    with pytest.raises(ValueError, match="g.tif: merge_depth_ratio must be > 0"):
        segment_volume(v, merge_depth_ratio=0.0, name="g.tif")
    with pytest.raises(ValueError, match="g.tif: join_relative_depth must be > 0"):
        segment_volume(v, join_relative_depth=-1.0, name="g.tif")
    with pytest.raises(ValueError, match="g.tif: merge_cut_fill must be > 0"):
        segment_volume(v, merge_cut_fill=0.0, name="g.tif")


def test_plates_fused_at_one_spot_give_two_grains():
    x, scan, _, _, contact = _plate_pair()
    # the dim contact is bright as solid on a spot of radius 5 (80 of its 812 voxels): the cut there
    # is as deep as the plates, but its mean depth is a small share of that
    scan[contact & (np.hypot(x[..., 1] - 21.5, x[..., 2] - 21.5) < 5)] = 30000
    res = segment_volume(scan, min_voxels=50)
    assert res.report["grains"] == 2 and res.report["merged"] == 0, res.report
    fused = segment_volume(scan, min_voxels=50, merge_cut_fill=None)
    assert fused.report["grains"] == 1 and fused.report["merged"] == 1, fused.report


def test_cut_fill_is_the_mean_depth_over_the_saddle():
    from mbgen.segment.regions import adjacency, merge_regions

    labels = np.zeros((4, 12, 12), np.int32)
    labels[:, :, :6], labels[:, :, 6:] = 1, 2
    dist = np.zeros(labels.shape, np.float32)
    # across the cut: a tent 1, 2, 3, 2, 1 over 5 of the 12 rows (mean 9 / 12 of 3 per plane), or
    # a single deep spot (3 of 48 faces at 3, the rest 0)
    dist[:, 2:7, :] = np.array([1, 2, 3, 2, 1], np.float32)[None, :, None]
    pairs, faces, saddle, fill = adjacency(labels, dist, fill=True)
    assert pairs.tolist() == [[1, 2]] and faces[0] == 48 and saddle[0] == 3
    assert fill[0] == pytest.approx(9 / 12 / 3)
    assert merge_regions(labels.copy(), dist, 0.8, cut_fill=0.15)[1] == 1
    spot = np.zeros(labels.shape, np.float32)
    spot[1, 5, :] = 3.0
    assert adjacency(labels, spot, fill=True)[3][0] == pytest.approx(1 / 48)
    assert merge_regions(labels.copy(), spot, 0.8, cut_fill=0.15)[1] == 0
    assert merge_regions(labels.copy(), spot, 0.8)[1] == 1
