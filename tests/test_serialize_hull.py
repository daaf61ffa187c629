import numpy as np
import pytest

from mbgen.serialize.hull import (farthest_point_subsample, inside_delaunay, inside_halfspace, inside_lp, orient_normals, remove_hidden,
                                  prepare_hull, remove_outliers)


def _sphere_points(n=500, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_prepare_hull_centres_and_scales_and_keeps_frame():
    pts = _sphere_points() * 3.0 + np.array([10.0, -2.0, 5.0])
    h = prepare_hull(pts, m=200, rng=0)
    assert h.m == 200
    np.testing.assert_allclose(h.translation, pts.mean(axis=0))
    assert h.scale == pytest.approx(3.0, rel=0.05)
    np.testing.assert_allclose(np.linalg.norm(h.points, axis=1), 3.0 / h.scale, atol=0.15)
    # the frame maps back exactly
    np.testing.assert_allclose(h.from_frame(h.to_frame(pts[:5])), pts[:5])


def test_farthest_point_subsample_is_even():
    pts = _sphere_points(4000, seed=1)
    idx = farthest_point_subsample(pts, 300, rng=0)
    sub = pts[idx]
    d = np.linalg.norm(sub[:, None] - sub[None], axis=-1) + np.eye(300) * 9
    rand = pts[np.random.default_rng(0).choice(4000, 300, replace=False)]
    dr = np.linalg.norm(rand[:, None] - rand[None], axis=-1) + np.eye(300) * 9
    # FPS keeps points apart: its closest pair is far wider than a random subset's
    assert d.min() > 3 * dr.min()
    assert len(np.unique(idx)) == 300


def test_inside_tests_agree_with_the_lp():
    rng = np.random.default_rng(2)
    H = rng.normal(size=(60, 3)) * np.array([2.0, 1.0, 0.5])
    h = prepare_hull(H, m=60, normalise=False)
    q = rng.uniform(-2.5, 2.5, size=(120, 3)) * np.array([1.0, 0.6, 0.3])
    # keep test points clear of the boundary, where tolerances could differ
    margin = np.max(q @ h.equations[:, :3].T + h.equations[:, 3], axis=1)
    q = q[np.abs(margin) > 1e-6]
    lp = inside_lp(h.points, q)
    assert 0 < lp.sum() < len(q)
    np.testing.assert_array_equal(inside_halfspace(h.equations, q), lp)
    np.testing.assert_array_equal(inside_delaunay(h.points, q), lp)


def test_remove_outliers_drops_strays():
    pts = _sphere_points(2000, seed=3)
    strays = np.array([[3.0, 0, 0], [0, -4.0, 0], [2.5, 2.5, 0]])
    keep = remove_outliers(np.vstack([pts, strays]), neighbours=8, std=2.0)
    assert not keep[-3:].any()
    assert keep[:-3].mean() > 0.9


@pytest.mark.parametrize(
    "pts, msg",
    [
        (np.zeros((5, 3)) + np.arange(5)[:, None], "distinct points"),
        (np.c_[np.random.default_rng(0).normal(size=(50, 2)), np.zeros(50)], "coplanar"),
        (np.r_[np.random.default_rng(0).normal(size=(50, 3)), [[np.nan, 0, 0]]], "NaN"),
        (np.zeros((50, 2)), "shape"),
    ],
)
def test_bad_points_are_clear_errors(pts, msg):
    with pytest.raises(ValueError, match=msg):
        prepare_hull(pts, m=100)


def test_non_positive_scale_is_an_error():
    with pytest.raises(ValueError, match="scale"):
        prepare_hull(_sphere_points(), m=100, scale=0.0)
    with pytest.raises(ValueError, match="scale"):
        prepare_hull(_sphere_points(), m=100, scale=-1.0)


def _ellipsoid(n=2000, seed=0, axes=(2.0, 1.2, 0.6)):
    """Points on an ellipsoid and their true outward normals."""
    u = _sphere_points(n, seed)
    a = np.asarray(axes)
    p = u * a
    nrm = u / a
    return p, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def test_orient_normals_leaves_a_consistent_field_alone():
    p, n = _ellipsoid()
    out, note = orient_normals(p, n)
    np.testing.assert_array_equal(out, n)
    assert note == ""
    # the whole field turned inward (a scanner's other convention) is left to the caller's global flip
    out, note = orient_normals(p, -n)
    assert np.all(np.sum(out * n, axis=1) > 0) and note == ""


def test_orient_normals_turns_a_flipped_patch_and_strays():
    p, n = _ellipsoid(seed=1)
    given = n.copy()
    cap = p[:, 0] > 1.4                       # one end's patch turned in
    strays = np.random.default_rng(2).choice(len(p), 40, replace=False)
    given[cap] *= -1
    given[strays] *= -1
    assert 0.05 < np.mean(np.sum(given * n, axis=1) < 0) < 0.2
    out, note = orient_normals(p, given)
    assert np.all(np.sum(out * n, axis=1) > 0)
    assert note == ""


def test_orient_normals_falls_back_to_the_centroid_rule_on_a_camera_facing_field():
    # a flat grain whose underside's normals face in, the field turning smoothly through the rim
    # (through the upward tangent), as stone 1's: no patch or neighbour test can see it
    p, n = _ellipsoid(4000, seed=3, axes=(2.0, 1.5, 0.5))
    up = np.array([0.0, 0.0, 1.0]) - n[:, 2:3] * n
    up /= np.maximum(np.linalg.norm(up, axis=1, keepdims=True), 1e-12)
    w = np.tanh(p[:, 2:3] / 0.1)
    smooth = w * n + (1.0 - np.abs(w)) * up
    smooth /= np.linalg.norm(smooth, axis=1, keepdims=True)
    assert np.mean(np.sum(smooth * n, axis=1) < 0) > 0.3
    out, note = orient_normals(p, smooth, name="stone 1")
    assert np.mean(np.sum(out * n, axis=1) > 0) > 0.99
    assert note.startswith("stone 1:") and "turned away from the centroid" in note


def test_prepare_hull_orients_the_normals_it_keeps():
    p, n = _ellipsoid(seed=4)
    given = n.copy()
    given[p[:, 1] > 0.9] *= -1
    h = prepare_hull(p, normals=given, m=500, orient=True)
    ref = prepare_hull(p, normals=n, m=500)
    assert np.all(np.sum(h.normals * ref.normals, axis=1) > 0)
    assert np.any(np.sum(prepare_hull(p, normals=given, m=500).normals * ref.normals, axis=1) < 0)


@pytest.mark.parametrize("kw", [dict(neighbours=0), dict(agree=1.0), dict(inward_max=-0.1)])
def test_orient_normals_bad_settings_are_clear_errors(kw):
    p, n = _ellipsoid(200)
    with pytest.raises(ValueError, match="grain 7: orienting normals needs"):
        orient_normals(p, n, name="grain 7", **kw)


def test_remove_hidden_drops_an_inner_shell_and_keeps_the_skin():
    outer = _sphere_points(3000, seed=5)
    inner = 0.5 * _sphere_points(600, seed=6)
    pts = np.vstack([outer, inner])
    # gamma 1.5 on a convex skin (the default 2.0 is the lenient one that hid no point of the
    # stones' skins, experiments/fit_angular "Normals")
    keep = remove_hidden(pts, views=40, sample=2000, gamma=1.5)
    assert keep[:3000].all()
    assert not keep[3000:].any()
    # off by default in prepare_hull, and then the hull is exactly as before
    np.testing.assert_array_equal(prepare_hull(pts, m=500).points, prepare_hull(pts, m=500, hidden_views=0).points)
    h = prepare_hull(pts, m=500, hidden_views=40, hidden_gamma=1.5)
    assert np.all(np.linalg.norm(h.points * h.scale, axis=1) > 0.9)
