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
