"""mbgen.serialize.init: normals and the interior seed, on a sphere and on a non-convex dumbbell."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mbgen.serialize.hull import prepare_hull
from mbgen.serialize.init import estimate_normals, interior_points, interior_seed, outward_normals
from mbgen.serialize.kernel import field_at_jit

R = 1.2


def _unit(x):
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _sphere(n=600, seed=0):
    x = _unit(np.random.default_rng(seed).normal(size=(n // 2, 3)))
    return R * np.concatenate([x, -x])  # antipodal pairs: centroid at the centre


@pytest.fixture(scope="module")
def sphere_hull():
    pts = _sphere()
    return prepare_hull(pts, m=len(pts), normals=_unit(pts), normalise=False, rng=0)


# two unit balls whose centres are 1.6 apart: a waist of radius 0.6 at x = 0, so much of the convex
# hull near the waist (|y, z| up to 1) lies outside the solid
C = np.array([[-0.8, 0, 0], [0.8, 0, 0]])


def _in_dumbbell(x, pad=0.0):
    return np.min(np.linalg.norm(x[:, None] - C[None], axis=-1), axis=1) < 1.0 + pad


@pytest.fixture(scope="module")
def dumbbell_hull():
    u = _unit(np.random.default_rng(1).normal(size=(3000, 3)))
    pts, nrm = [], []
    for i, c in enumerate(C):
        p = c + u
        keep = np.linalg.norm(p - C[1 - i], axis=1) >= 1.0  # the part of each sphere on the union's surface
        pts.append(p[keep])
        nrm.append(u[keep])
    return prepare_hull(np.concatenate(pts), m=1500, normals=np.concatenate(nrm), normalise=False, rng=0)


def test_estimate_normals_are_outward_radial_on_a_sphere():
    pts = _sphere()
    nrm = estimate_normals(pts)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-9)
    assert np.min(np.sum(nrm * _unit(pts), axis=1)) > 0.99


def test_outward_normals_point_outwards_whichever_way_they_came(sphere_hull):
    radial = _unit(sphere_hull.points)
    out = outward_normals(sphere_hull)
    np.testing.assert_allclose(out, sphere_hull.normals)  # already outward: kept
    inward = dataclasses.replace(sphere_hull, normals=-sphere_hull.normals)
    np.testing.assert_allclose(outward_normals(inward), sphere_hull.normals)  # flipped back
    missing = dataclasses.replace(sphere_hull, normals=None)
    assert np.min(np.sum(outward_normals(missing) * radial, axis=1)) > 0.99  # PCA estimates, outward


def test_interior_points_are_inside_with_their_inscribed_radius(sphere_hull):
    q, r = interior_points(sphere_hull, grid=12)
    assert len(q) > 100
    assert sphere_hull.contains(q).all()
    # r is the distance to the nearest of the 600 sample points: at least the distance to the sphere,
    # and at most the samples' covering radius (the widest gap, probed densely) more
    exact = R - np.linalg.norm(q, axis=1)
    probe = R * _unit(np.random.default_rng(9).normal(size=(20000, 3)))
    gap = cKDTree(sphere_hull.points).query(probe)[0].max()
    assert (exact > 0).all()
    assert (r >= exact - 1e-9).all() and (r - exact <= gap).all()


def test_interior_points_leave_out_the_hull_outside_a_concave_grain(dumbbell_hull):
    h = dumbbell_hull
    q, _ = interior_points(h, grid=20)
    axes = [np.linspace(h.lo[i], h.hi[i], 20) for i in range(3)]
    box = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    in_hull_not_grain = h.contains(box) & ~_in_dumbbell(box, pad=0.1)
    assert in_hull_not_grain.sum() > 20  # the waist leaves room to get this wrong
    # every kept point is in the solid (up to the sampling of the surface)
    assert _in_dumbbell(q, pad=0.05).all()


@pytest.mark.parametrize("name", ["sphere_hull", "dumbbell_hull"])
def test_interior_seed_is_inside_calibrated_and_seeded(request, name):
    h = request.getfixturevalue(name)
    n = 8
    k, c = interior_seed(h, n, grid=16, rng=3)
    assert k.shape == (n,) and c.shape == (n, 3)
    # every control point inside the hull, straight from its facet equations a·x + b <= 0
    assert np.all(c @ h.equations[:, :3].T + h.equations[:, 3] <= 1e-9)
    assert (k > 0).all()
    # the one scale factor puts the median of f over H at 1
    f = np.asarray(field_at_jit(k.astype(np.float32), c.astype(np.float32), h.points.astype(np.float32)))
    assert np.median(f) == pytest.approx(1.0, rel=1e-4)
    k2, c2 = interior_seed(h, n, grid=16, rng=3)
    np.testing.assert_array_equal(k, k2)
    np.testing.assert_array_equal(c, c2)
    _, c3 = interior_seed(h, n, grid=16, rng=4)
    assert not np.allclose(c, c3)


def test_interior_seed_with_more_points_than_candidates(sphere_hull):
    # a 4³ grid keeps 8 interior points; 20 control points are drawn from them with repeats
    q, _ = interior_points(sphere_hull, grid=4)
    k, c = interior_seed(sphere_hull, 20, grid=4, rng=0)
    assert len(q) < 20 and c.shape == (20, 3)
    assert sphere_hull.contains(c).all()
    assert set(map(tuple, c)) <= set(map(tuple, q))


def _cube_points(per_face=20):
    # a cube [-1, 1]^3 sampled on a grid on each face, with its face normals
    g = np.linspace(-1, 1, per_face)
    a, b = [x.ravel() for x in np.meshgrid(g, g, indexing="ij")]
    pts, nrm = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.zeros((len(a), 3))
            p[:, axis] = sign
            p[:, (axis + 1) % 3], p[:, (axis + 2) % 3] = a, b
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(p), nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm)


def test_edge_scores_are_zero_on_faces_and_high_on_edges():
    from mbgen.serialize.init import edge_scores

    pts, nrm = _cube_points()
    s, mean = edge_scores(pts, nrm, neighbours=8)
    face = np.sum(np.abs(pts) > 0.7, axis=1) == 1  # well inside a face
    corner = np.sum(np.abs(pts) > 0.999, axis=1) == 3
    assert np.max(s[face]) < 1e-9
    assert np.min(s[corner]) > 0.2
    np.testing.assert_allclose(np.linalg.norm(mean, axis=1), 1.0, atol=1e-9)


def test_edge_centres_sit_inside_at_the_cube_corners_and_edges():
    from mbgen.serialize.init import edge_centres

    pts, nrm = _cube_points()
    hull = prepare_hull(pts, m=len(pts), normals=nrm, normalise=False, rng=0)
    c, k = edge_centres(hull, 8, depth=0.3)
    assert c.shape == (8, 3) and k.shape == (8,)
    # the first picks are the 8 corners (the highest scores, spread apart): each centre lies on
    # the inward diagonal of one corner, 0.3 from it, and k = 0.3^2
    corners = np.sign(c)
    assert len({tuple(x) for x in corners}) == 8
    np.testing.assert_allclose(np.linalg.norm(corners - c, axis=1), 0.3, atol=0.06)
    np.testing.assert_allclose(k, 0.09, rtol=1e-9)
    assert np.all(np.abs(c) < 1.0)


def test_interior_seed_with_edge_fraction_keeps_n_points(sphere_hull):
    k, c = interior_seed(sphere_hull, 10, grid=12, rng=0, edge_fraction=0.3, edge_depth=0.2)
    assert k.shape == (10,) and c.shape == (10, 3) and np.all(k > 0)
    f = np.asarray(field_at_jit(k.astype(np.float32), c.astype(np.float32), sphere_hull.points.astype(np.float32)))
    np.testing.assert_allclose(np.median(f), 1.0, rtol=1e-4)
