"""The separable grid evaluation behind mesh_metaball agrees with the jitted reference field."""

import jax.numpy as jnp
import numpy as np

from mbgen import metaball as mb


def test_grid_values_match_reference_field():
    rng = np.random.default_rng(1)
    k = rng.uniform(0.005, 0.02, 40)
    c = rng.normal(size=(40, 3)) * 0.4
    origin, h, shape = np.array([-1.2, -1.1, -1.0]), 0.05, (20, 23, 26)
    fast = mb._grid_values(k, c, origin, h, shape)
    axes = [origin[i] + h * np.arange(shape[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    ref = mb._radius_field(jnp.asarray(k, jnp.float32), jnp.asarray(c, jnp.float32), jnp.asarray(grid, jnp.float32))
    ref = np.asarray(ref).reshape(shape)
    assert fast.shape == shape and fast.dtype == np.float32
    np.testing.assert_allclose(fast, ref, rtol=2e-5)


def test_grid_node_on_control_point_is_inside():
    vals = mb._grid_values(np.array([1.0]), np.zeros((1, 3)), np.array([-1.0, -1.0, -1.0]), 1.0, (3, 3, 3))
    assert np.isfinite(vals).all() and vals[1, 1, 1] < 1e-12  # huge finite field there: inside, no NaN
    np.testing.assert_allclose(vals[0, 1, 1], 1.0, rtol=1e-6)
