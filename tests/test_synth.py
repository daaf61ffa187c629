"""Synthetic grains and volumes: determinism, closed meshes, exact voxel masks, calibration, packing."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from mbgen.synth import make_grains, population_params
from mbgen.synth.measure import compare_to_table, mask_measures, mesh_measures
from mbgen.synth.voxels import grain_mask, voxel_fraction
from mbgen.synth.volume import make_volume


def test_same_seed_same_grains_and_prefix_stable():
    a = make_grains("ottawa", 3, seed=7)
    b = make_grains("ottawa", 3, seed=7)
    c = make_grains("ottawa", 2, seed=7)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.vertices, y.vertices)
    # grain i depends on (seed, i) only
    np.testing.assert_array_equal(a[1].vertices, c[1].vertices)
    assert not np.allclose(a[0].vertices[:10], make_grains("ottawa", 1, seed=8)[0].vertices[:10])


@pytest.mark.parametrize("kind", ["ottawa", "cobble"])
def test_grains_are_closed_and_sized(kind):
    p = population_params(kind)
    # force both non-star-shaped features so they are exercised too
    grains = make_grains(kind, 4, seed=1, lobe_probability=1.0, dent_probability=1.0)
    for g in grains:
        assert g.is_watertight and g.is_winding_consistent and g.volume > 0
        d = np.cbrt(6 * g.volume / np.pi)
        assert d == pytest.approx(g.metadata["equivalent_diameter"], rel=1e-9)
        assert p["diameter_min"] <= d <= p["diameter_max"]
        np.testing.assert_allclose(g.center_mass, 0.0, atol=1e-6 * d)
        assert g.metadata["units"] == p["units"]


def test_lobe_makes_grain_non_convex():
    plain = make_grains("ottawa", 6, seed=3, lobe_probability=0.0, dent_probability=0.0, roughness=0.0)
    lobed = make_grains("ottawa", 6, seed=3, lobe_probability=1.0, dent_probability=1.0, roughness=0.0,
                        lobe_blend=0.0)
    conv = lambda g: g.volume / g.convex_hull.volume  # noqa: E731
    # without roughness a plain grain is an ellipsoid (convex); lobes and dents take volume away
    # from the hull
    assert min(conv(g) for g in plain) > 0.99
    assert np.mean([conv(g) for g in lobed]) < 0.98


def test_unknown_knob_and_population():
    with pytest.raises(ValueError, match="unknown generator knob"):
        make_grains("ottawa", 1, roughnes=0.1)
    with pytest.raises(ValueError, match="unknown grain population"):
        make_grains("basalt", 1)


def test_voxel_mask_of_sphere_matches_closed_form():
    r = 10.0
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=r)
    mask, origin = grain_mask(sphere, 0.5)
    # centre sampling of a 40-voxel-wide ball: volume within 0.5 %, every inside voxel inside
    assert mask.sum() * 0.125 == pytest.approx(4 / 3 * np.pi * r**3, rel=5e-3)
    centres = origin + np.argwhere(mask) * 0.5
    assert np.linalg.norm(centres, axis=1).max() <= r
    frac = voxel_fraction(sphere, 2.0, (-12, -12, -12), (13, 13, 13), supersample=4)
    assert frac.sum() * 8.0 == pytest.approx(sphere.volume, rel=2e-2)
    assert 0 < frac.min() + 1e-9 and frac.max() <= 1.0 and ((frac > 0) & (frac < 1)).any()


def test_measures_of_sphere_and_ellipsoid():
    s = trimesh.creation.icosphere(subdivisions=5, radius=250.0)
    m = mesh_measures(s, 7.3)
    assert m["flatness"] == pytest.approx(1.0, abs=0.01) and m["elongation"] == pytest.approx(1.0, abs=0.01)
    # smoothed marching cubes over-estimates a sphere's area by about 1 % at 68 voxels across
    assert m["sphericity"] == pytest.approx(1.0, abs=0.02)
    assert m["convexity"] == pytest.approx(1.0, abs=0.01)
    e = s.copy()
    e.apply_scale([1.3, 1.0, 0.7])
    m = mesh_measures(e, 7.3)
    assert m["flatness"] == pytest.approx(0.7, abs=0.01) and m["elongation"] == pytest.approx(1 / 1.3, abs=0.01)
    assert m["major"] * m["middle"] * m["minor"] == pytest.approx(m["equivalent_diameter"] ** 3, rel=1e-9)
    with pytest.raises(ValueError, match="too few"):
        mask_measures(np.ones((1, 1, 2), bool), 1.0)


def test_ottawa_calibration_loose(shared_data):
    """60 grains; the full check (500 grains within 3 % / 25 %) is experiments/calibration.

    Bounds: on 60 grains the standard error of a mean is std/√60, at most 0.11/√60 ≈ 0.014 for
    flatness and elongation (≈ 1.9 % of their means), so 3 % + 2 standard errors ≈ 7 %; the
    relative standard error of a standard deviation is ≈ 1/√(2·59) ≈ 9 %, so 25 % + 2.5 of those.
    """
    grains = make_grains("ottawa", 60, seed=11)
    table = compare_to_table([mesh_measures(g, 7.3) for g in grains], shared_data / "sand-atlas" / "ottawa-0000009.csv",
                             mean_tol=0.07, std_tol=0.47)
    assert table.ok.all(), table.to_string()


def test_packed_volume_has_contacts_and_truth():
    vol, labels, info = make_volume("ottawa", 14, seed=2, shape=[64, 64, 64], voxel_size=30.0)
    from scipy import ndimage

    assert vol.dtype == np.uint16 and labels.shape == vol.shape == (64, 64, 64)
    n = int(labels.max())
    assert n == info["count"] >= 5
    for lab in range(1, n + 1):
        m = labels == lab
        on_floor = np.argwhere(m)[:, 0].min() <= 1  # margin 1: resting on the floor
        # grains touch at their surfaces, so voxel centres of touching grains may be 2 voxels apart
        ring = ndimage.binary_dilation(m, iterations=2) & ~m
        assert on_floor or (labels[ring] > 0).any(), f"grain {lab} floats"
    # grains bright, background dark, like the scan it imitates
    assert vol[labels > 0].mean() > vol[labels == 0].mean() + 10000
    again, labels2, _ = make_volume("ottawa", 14, seed=2, shape=[64, 64, 64], voxel_size=30.0)
    np.testing.assert_array_equal(again, vol)
    np.testing.assert_array_equal(labels2, labels)


@pytest.mark.parametrize("kind", ["rod", "plate", "shell"])
def test_elongated_and_shelly_grains_are_closed_and_sized(kind):
    from mbgen.synth import make_grains, population_params

    p = population_params(kind)
    meshes = make_grains(kind, 3, seed=2, resolution=48)
    for m in meshes:
        assert m.is_watertight and m.volume > 0 and m.metadata["shape"] == kind
        # the length drawn is tip to tip along the grain's longest extent
        assert p["length_min"] * 0.9 <= np.ptp(m.vertices @ _principal(m), axis=0).max() <= p["length_max"] * 1.05
        assert m.metadata["envelope_volume"] >= 0.97 * m.volume  # grid-counted, within a few %


def test_a_closed_shell_is_hollow():
    from mbgen.synth import make_grains

    m = make_grains("shell", 1, seed=0, resolution=48, style_probability=[1.0, 0.0, 0.0])[0]
    assert m.metadata["style"] == "closed" and len(m.split(only_watertight=False)) == 2
    assert m.volume < 0.9 * m.metadata["envelope_volume"]


@pytest.mark.slow
def test_shell_with_nodes_a_hair_from_its_surface_is_closed():
    # grain 20 of the shell volume of seed 3 (experiments/segment/whole.py): nodes within ~1e-8 of
    # its inner surface once gave vertices that trimesh merged into an open mesh (RuntimeError)
    grains = make_grains("shell", 21, seed=np.random.SeedSequence(3).spawn(3)[0])
    assert all(m.is_watertight and m.volume > 0 for m in grains)
    assert grains[20].metadata["style"] == "closed" and len(grains[20].split(only_watertight=False)) == 2


def _principal(mesh):
    v = mesh.vertices - mesh.vertices.mean(axis=0)
    return np.linalg.svd(v, full_matrices=False)[2].T


def test_packed_grains_touch_without_overlap():
    from mbgen.synth.volume import pack_grains

    # two flat boxes 5.3 voxels tall in a box just wide enough for one: the second lands on the
    # first, face to face, at a height that is no whole number of voxels
    slab = trimesh.creation.box(extents=(5.3, 6.0, 6.0))
    slab.apply_translation(-slab.bounds[0])
    labels, fraction, placed = pack_grains([slab, slab.copy()], (20, 10, 10), 1.0, rng=0, margin=1)
    assert placed == [0, 1] and labels.max() == 2
    column = fraction[:, 4, 4]
    # solid from the floor (the lower face of plane 1) up to 0.5 + 2 × 5.3 = 11.1, no gap between
    # the two, and as much solid as both hold (the earlier voxel-centre contact left a gap or an
    # overlap of up to a voxel: here a dim plane of 0.67); 3 sub-samples per voxel place each face
    # within 1/6 voxel
    assert column[1:11].min() > 0.99 and column[12:].max() == 0
    assert column.sum() == pytest.approx(10.6, abs=0.34)
    assert fraction.sum() == pytest.approx(2 * slab.volume, abs=0.34 * 36)


def test_ottawa_grain_whose_processed_mesh_opens_is_closed():
    # grain 21 of `data=ottawa_100 seed=2`: trimesh's vertex merging fused two float32 marching-cubes
    # vertices into an open mesh (RuntimeError, the paper study's run stopped); the unprocessed mesh is closed
    grain = make_grains("ottawa", 22, seed=2)[21]
    assert grain.is_watertight and grain.is_winding_consistent and grain.volume > 0
