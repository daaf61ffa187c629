"""mbgen.serialize.gradient: anomaly cleaning and the gradient search, on a sphere where the answer is known.

One control point of strength k at the centre of a sphere of radius r has f = k / r² on the
sphere, so f = 1 there exactly when k = r²: every loss of the search is 0 at (k, c) = (r², 0).
"""

import jax.numpy as jnp
import numpy as np
import pytest

from mbgen.serialize.gradient import GSParams, switch_off_stray_points, descend, gradient_search
from mbgen.serialize.hull import prepare_hull

R = 1.3
START_K, START_C = 0.5 * R**2, [0.15, -0.1, 0.05]


@pytest.fixture(scope="module")
def sphere():
    x = np.random.default_rng(0).normal(size=(200, 3))
    # antipodal pairs: the centroid, which prepare_hull moves to the origin, is the sphere's centre
    x = np.concatenate([x, -x])
    pts = R * x / np.linalg.norm(x, axis=1, keepdims=True)
    h = prepare_hull(pts, m=400, normalise=False, rng=0)
    f32 = lambda a: jnp.asarray(a, jnp.float32)[None]
    return dict(hull=h, H=f32(h.points), w=f32(np.ones(h.m)), eq=f32(h.equations),
                N=f32(h.points / np.linalg.norm(h.points, axis=1, keepdims=True)))


def _start():
    return jnp.array([[START_K]], jnp.float32), jnp.array([[START_C]], jnp.float32)


def test_switch_off_stray_points_zeroes_outside_and_negative_points_only(sphere):
    eq = sphere["eq"]
    k = jnp.array([[0.4, -0.2, 0.3, 0.5, 0.0]], jnp.float32)
    c = jnp.array([[[0.0, 0, 0], [0.2, 0, 0], [5.0, 0, 0], [0, 0.9 * R, 0], [0, 0, 0.1]]], jnp.float32)
    out = np.asarray(switch_off_stray_points(k, c, eq))
    # negative k (sign abnormality) and a centre far outside (overflow) go to 0; the rest are kept as they are
    np.testing.assert_array_equal(out, np.float32([[0.4, 0.0, 0.0, 0.5, 0.0]]))
    # one grain without the leading axis: the same answer
    np.testing.assert_array_equal(np.asarray(switch_off_stray_points(k[0], c[0], eq[0])), out[0])


@pytest.mark.parametrize("loss", ["radial", "mse", "piecewise"])
def test_one_point_recovers_the_sphere(sphere, loss):
    p = GSParams(steps=150, lr=0.03, optimizer="adam", loss=loss, reduction="mean", rounds=2, schedule="cosine")
    k0, c0 = _start()
    k, c, hist = gradient_search(k0, c0, sphere["H"], sphere["w"], sphere["eq"], p)
    assert hist.shape == (p.rounds * p.steps, 1)
    assert float(k[0, 0]) == pytest.approx(R**2, rel=0.01)
    np.testing.assert_allclose(np.asarray(c[0, 0]), 0.0, atol=0.01)
    assert float(hist[-1, 0]) < 1e-3 * float(hist[0, 0])


def test_descend_with_the_papers_sgd_lowers_the_loss(sphere):
    """Plain gradient descent M <- M − η∇L (Eq. 11) on the summed squared error (Eq. 10).

    Eq. 12's |f − 1| branch has a kink at the optimum, where a constant step chatters, so the
    monotone descent is checked on the smooth loss.
    """
    p = GSParams(steps=100, lr=2e-4, optimizer="sgd", loss="mse", reduction="sum", rounds=1)
    k0, c0 = _start()
    k, c, hist = descend(k0, c0, sphere["H"], sphere["w"], p)
    h = np.asarray(hist[:, 0])
    assert h.shape == (p.steps,)
    assert h[-1] < 0.05 * h[0]
    assert np.all(np.diff(h) <= 1e-6 * h[:-1])  # a small step on this smooth bowl never climbs
    assert float(k[0, 0]) == pytest.approx(R**2, rel=0.05)


def test_offset_constraints_are_met_by_the_true_sphere(sphere):
    """At (r², 0) f > 1 just inside and f < 1 just outside: the hinge adds nothing and descent stays put.

    (SGD, not Adam: Adam rescales float32 round-off gradients at the optimum to full-size steps.)
    """
    p = GSParams(steps=20, lr=0.01, optimizer="sgd", loss="radial", reduction="mean", rounds=1, offset=0.05)
    k0, c0 = jnp.array([[R**2]], jnp.float32), jnp.zeros((1, 1, 3), jnp.float32)
    k, c, hist = descend(k0, c0, sphere["H"], sphere["w"], p, sphere["N"])
    assert float(jnp.max(hist)) < 1e-10
    assert float(k[0, 0]) == pytest.approx(R**2, rel=1e-5)
    np.testing.assert_allclose(np.asarray(c), 0.0, atol=1e-5)
    # too weak a point (surface inside H) breaks the inside constraints: the hinge is on
    kw = jnp.array([[0.8 * R**2]], jnp.float32)
    _, _, h_off = descend(kw, c0, sphere["H"], sphere["w"], p, sphere["N"])
    _, _, h_no = descend(kw, c0, sphere["H"], sphere["w"], p._replace(offset=0.0))
    assert float(h_off[0, 0]) > float(h_no[0, 0])


def test_zero_rounds_only_clean(sphere):
    p = GSParams(steps=10, lr=0.01, optimizer="adam", loss="radial", reduction="mean", rounds=0)
    k0 = jnp.array([[0.5, -0.1, 0.2]], jnp.float32)
    c0 = jnp.array([[[0.0, 0, 0], [0.1, 0, 0], [0, 0, 3 * R]]], jnp.float32)
    k, c, hist = gradient_search(k0, c0, sphere["H"], sphere["w"], sphere["eq"], p)
    assert hist.shape == (0, 1)
    np.testing.assert_array_equal(np.asarray(k), np.float32([[0.5, 0.0, 0.0]]))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(c0))
    k, _, _ = gradient_search(k0, c0, sphere["H"], sphere["w"], sphere["eq"], p, clean_end=False)
    np.testing.assert_array_equal(np.asarray(k), np.asarray(k0))


@pytest.mark.parametrize("field, value, match", [
    ("optimizer", "lbfgs", "gs.optimizer must be 'sgd' or 'adam', got 'lbfgs'"),
    ("schedule", "linear", "gs.schedule must be 'constant' or 'cosine', got 'linear'"),
    ("loss", "l1", "unknown loss 'l1'"),
])
def test_bad_options_are_clear_errors(sphere, field, value, match):
    p = GSParams(steps=2, lr=0.01, optimizer="adam", loss="radial", reduction="mean", rounds=1)._replace(**{field: value})
    k0, c0 = _start()
    with pytest.raises(ValueError, match=match):
        gradient_search(k0, c0, sphere["H"], sphere["w"], sphere["eq"], p)
