"""The separable grid evaluation behind mesh_metaball (one compiled loop for every shape) agrees with the reference field."""

import jax.numpy as jnp
import numpy as np

from mbgen import grid
from mbgen import metaball as mb


def _reference(k, c, origin, h, shape):
    """The reference field `mb._radius_field` on the flattened grid, reshaped to it."""
    axes = [origin[i] + h * np.arange(shape[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    ref = mb._radius_field(jnp.asarray(k, jnp.float32), jnp.asarray(c, jnp.float32), jnp.asarray(grid, jnp.float32))
    return np.asarray(ref).reshape(shape)


def test_radius_field_on_grid_matches_reference_field():
    rng = np.random.default_rng(1)
    k = rng.uniform(0.005, 0.02, 40)
    c = rng.normal(size=(40, 3)) * 0.4
    origin, h, shape = np.array([-1.2, -1.1, -1.0]), 0.05, (20, 23, 26)
    fast = grid.radius_field_on_grid(k, c, origin, h, shape)
    assert fast.shape == shape and fast.dtype == np.float32
    np.testing.assert_allclose(fast, _reference(k, c, origin, h, shape), rtol=2e-5)


def test_grid_node_on_control_point_is_inside():
    vals = grid.radius_field_on_grid(np.array([1.0]), np.zeros((1, 3)), np.array([-1.0, -1.0, -1.0]), 1.0, (3, 3, 3))
    assert np.isfinite(vals).all() and vals[1, 1, 1] < 1e-12  # huge finite field there: inside, no NaN
    np.testing.assert_allclose(vals[0, 1, 1], 1.0, rtol=1e-6)


def test_occupied_box_is_the_inside_nodes_plus_one_cell():
    vals = np.full((5, 6, 7), 2.0)
    vals[1:3, 2, 3:5] = 0.5
    lo, hi = grid.occupied_box(vals, np.array([10.0, 20.0, 30.0]), 0.5)
    np.testing.assert_allclose(lo, [10.0, 20.5, 31.0])
    np.testing.assert_allclose(hi, [11.5, 21.5, 32.5])
    assert grid.occupied_box(vals, np.zeros(3), 1.0, level=0.1) is None


def test_grid_equals_its_slices_and_the_reference():
    # a meshing-size grid of odd sides: the same values as its one-node-thick slices and as the
    # reference field on the flattened grid
    rng = np.random.default_rng(2)
    k = rng.uniform(0.005, 0.02, 5)
    c = rng.normal(size=(5, 3)) * 0.3
    origin, h, shape = np.array([-1.0, -0.9, -1.1]), 0.06, (33, 35, 37)
    whole = grid.radius_field_on_grid(k, c, origin, h, shape)
    small = [grid.radius_field_on_grid(k, c, origin + np.array([i * h, 0, 0]), h, (1, 35, 37)) for i in range(33)]
    assert whole.shape == shape and whole.dtype == np.float32
    np.testing.assert_allclose(whole, np.concatenate(small), rtol=1e-5)
    np.testing.assert_allclose(whole, _reference(k, c, origin, h, shape), rtol=2e-5)
    # a node exactly on a control point: inside, finite
    on = grid.radius_field_on_grid(np.array([1.0]), np.zeros((1, 3)), np.full(3, -2.0), 0.125, (33, 33, 33))
    assert np.isfinite(on).all() and on[16, 16, 16] < 1e-12


def _blob(seed, n=40):
    rng = np.random.default_rng(seed)
    axes = rng.uniform(0.5, 1.0, 3)
    c = rng.normal(size=(n, 3))
    c *= (rng.uniform(0, 1, (n, 1)) ** (1 / 3) * 0.8 * axes) / np.linalg.norm(c, axis=1, keepdims=True)
    return rng.uniform(0.005, 0.02, n), c


def test_metaball_grid_is_the_cube_cropped_to_the_solid():
    # the grid's nodes are the cube's (resolution + 5 a side), cropped on the shorter sides; the
    # values are the cube's at those nodes, and the cropped faces are outside the solid
    k, c = _blob(3)
    vals, origin, h = grid.metaball_grid(k, c, resolution=32)
    n = 32 + 5
    assert max(vals.shape) == n and min(vals.shape) < n
    for axis in range(3):
        if vals.shape[axis] < n:
            assert np.all(np.take(vals, 0, axis=axis) > 1) and np.all(np.take(vals, -1, axis=axis) > 1)
    again = grid.radius_field_on_grid(k, c, origin, h, vals.shape)
    np.testing.assert_allclose(vals, again, rtol=1e-6)


def test_bounded_grid_gives_the_same_mesh():
    # exact=False: the nodes away from the surface hold bounds, on the right side of 1; every node
    # of a cell the level crosses keeps its value, so marching cubes makes the same mesh
    from skimage import measure

    for seed in range(4):
        k, c = _blob(seed)
        exact, o1, h1 = grid.metaball_grid(k, c, resolution=40)
        bounded, o2, h2 = grid.metaball_grid(k, c, resolution=40, exact=False)
        assert exact.shape == bounded.shape and h1 == h2 and np.array_equal(o1, o2)
        np.testing.assert_array_equal(exact <= 1, bounded <= 1)
        changed = ~np.isclose(exact, bounded, rtol=1e-6)
        assert changed.mean() > 0.2  # most far nodes got bounds
        v1, f1, _, _ = measure.marching_cubes(exact, level=1.0)
        v2, f2, _, _ = measure.marching_cubes(bounded, level=1.0)
        np.testing.assert_array_equal(f1, f2)
        # the summed nodes agree to float32 rounding, which depends on a node's place in the
        # vectorised row (a row starts at its first summed block); where the level crosses an
        # edge whose two values nearly equal 1, that rounding moves the vertex by up to ~1e-3 cell
        np.testing.assert_allclose(v1, v2, atol=5e-3)
        assert np.median(np.abs(v1 - v2)) < 1e-5


def test_bounded_grid_keeps_the_inside_nodes_with_a_negative_weight():
    # a negative k lowers f most where it is nearest: the bounds take it from the block's nearest
    # point for the lower bound and its farthest for the upper one (the other way round for k > 0;
    # taken like a positive one, 165 nodes of these 40 grids came out on the wrong side)
    for seed in range(40):
        rng = np.random.default_rng(seed)
        c = rng.normal(0.0, 0.3, (10, 3))
        k = rng.uniform(0.01, 0.05, 10)
        k[0] = -rng.uniform(0.005, 0.05)
        origin = c.min(axis=0) - 0.6
        h = float((c.max(axis=0) - c.min(axis=0) + 1.2).max() / 27)
        exact = grid.radius_field_on_grid(k, c, origin, h, (28, 28, 28))
        bounded = grid.radius_field_on_grid(k, c, origin, h, (28, 28, 28), exact=False)
        np.testing.assert_array_equal(exact <= 1, bounded <= 1)
