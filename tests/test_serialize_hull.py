import numpy as np
import pytest

from mbgen.serialize.hull import (farthest_point_subsample, inside_delaunay, inside_halfspace, inside_lp,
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
