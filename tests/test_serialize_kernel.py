import jax.numpy as jnp
import numpy as np
import pytest

from mbgen.metaball import field
from mbgen.serialize.kernel import loss_and_grad, numpy_fitness, point_loss, population_fitness


def test_population_fitness_matches_numpy_and_the_foundation_field():
    rng = np.random.default_rng(0)
    G, P, m, n = 2, 11, 64, 5  # P not a multiple of the chunk: exercises the padding
    H = rng.normal(size=(G, m, 3))
    k = rng.uniform(0.01, 0.2, size=(G, P, n))
    c = rng.normal(size=(G, P, n, 3)) * 0.3
    w = np.ones((G, m))
    F = np.asarray(population_fitness(*(jnp.asarray(a, jnp.float32) for a in (k, c, H, w)), chunk=4))
    for g in range(G):
        np.testing.assert_allclose(F[g], numpy_fitness(k[g], c[g], H[g]), rtol=1e-4)
        f = np.asarray(field(k[g, 3], c[g, 3], H[g]))
        assert F[g, 3] == pytest.approx(np.sum((f - 1) ** 2), rel=1e-4)


def test_zero_weight_points_do_not_count():
    rng = np.random.default_rng(1)
    H = rng.normal(size=(1, 32, 3))
    k, c = rng.uniform(0.1, 0.2, (1, 3, 4)), rng.normal(size=(1, 3, 4, 3)) * 0.2
    w = np.ones((1, 32))
    w[0, 16:] = 0
    F = population_fitness(*(jnp.asarray(a, jnp.float32) for a in (k, c, H, w)))
    np.testing.assert_allclose(F[0], numpy_fitness(k[0], c[0], H[0, :16]), rtol=1e-4)


def test_piecewise_loss_closed_form():
    f = jnp.array([0.5, 1.0, 1.5, 3.0])
    want = [0.25 + 2 - 1, 0.0, 0.5, 4.0]  # paper Eq. 12, each branch
    np.testing.assert_allclose(point_loss(f, "piecewise"), want, rtol=1e-6)
    np.testing.assert_allclose(point_loss(jnp.array([4.0]), "radial"), [0.25], rtol=1e-6)
    with pytest.raises(ValueError, match="unknown loss"):
        point_loss(f, "huber")


def test_loss_gradient_matches_finite_differences():
    rng = np.random.default_rng(2)
    H = jnp.asarray(rng.normal(size=(1, 50, 3)))
    k = jnp.asarray(rng.uniform(0.1, 0.3, (1, 4)))
    c = jnp.asarray(rng.normal(size=(1, 4, 3)) * 0.2)
    w = jnp.ones((1, 50))
    v, (gk, gc) = loss_and_grad(k, c, H, w, "radial")
    eps = 1e-3
    dk = jnp.zeros_like(k).at[0, 1].set(eps)
    num = (loss_and_grad(k + dk, c, H, w, "radial")[0] - loss_and_grad(k - dk, c, H, w, "radial")[0]) / (2 * eps)
    assert float(gk[0, 1]) == pytest.approx(float(num), rel=2e-2)


def test_surface_misfit_known_answers_for_one_ball():
    # one control point at the origin with k = r^2 is the sphere of radius r: f = r^2/|x|^2,
    # |grad f| = 2 r^2/|x|^3, so at |x| = s the first-order distance is (r^2/s^2 - 1) s^3 / (2 r^2)
    from mbgen.serialize.kernel import surface_misfit

    r = 0.7
    k = jnp.array([r * r])
    c = jnp.zeros((1, 3))
    u = np.array([[1.0, 0, 0], [0, 0.6, 0.8], [0, 0, -1.0]])
    for s in (r, 2 * r, 0.5 * r):
        d2, nm = surface_misfit(k, c, jnp.asarray(s * u), jnp.asarray(u))
        expect = ((r * r / s**2 - 1.0) * s**3 / (2 * r * r)) ** 2
        np.testing.assert_allclose(np.asarray(d2), expect, rtol=1e-5, atol=1e-10)
        np.testing.assert_allclose(np.asarray(nm), 0.0, atol=1e-6)  # outward normals agree
    _, nm = surface_misfit(k, c, jnp.asarray(r * u), jnp.asarray(-u))
    np.testing.assert_allclose(np.asarray(nm), 2.0, atol=1e-6)  # inward normals: the worst misfit
    t = np.array([[0.0, 1.0, 0], [0, 0.8, -0.6], [1.0, 0, 0]])  # tangent to the sphere: cos = 0
    _, nm = surface_misfit(k, c, jnp.asarray(r * u), jnp.asarray(t))
    np.testing.assert_allclose(np.asarray(nm), 1.0, atol=1e-6)


@pytest.mark.parametrize("kind", ["piecewise", "mse", "radial"])
def test_written_out_gradient_matches_autodiff(kind):
    # the gradient search's gradient (point_loss_and_grad: dl/df pulled back by hand) against
    # reverse-mode autodiff of the same loss, with a centre close to a point (the clamp's side)
    import jax

    from mbgen.serialize.kernel import loss, point_loss_and_grad

    rng = np.random.default_rng(3)
    H = jnp.asarray(rng.normal(size=(2, 300, 3)), jnp.float32)
    k = jnp.asarray(rng.uniform(0.01, 0.3, (2, 9)), jnp.float32)
    c = jnp.asarray(rng.normal(size=(2, 9, 3)) * 0.4, jnp.float32)
    c = c.at[0, 0].set(H[0, 0] + 1e-3)
    w = jnp.asarray(rng.uniform(0.0, 1.0, (2, 300)), jnp.float32)
    per_ad = loss(k, c, H, w, kind)
    gk_ad, gc_ad = jax.grad(lambda kk, cc: jnp.sum(loss(kk, cc, H, w, kind)), argnums=(0, 1))(k, c)
    per, (gk, gc) = point_loss_and_grad(k, c, H, w, kind)
    np.testing.assert_allclose(per, per_ad, rtol=1e-5)
    np.testing.assert_allclose(gk, gk_ad, rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(gk_ad))))
    np.testing.assert_allclose(gc, gc_ad, rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(gc_ad))))
    with pytest.raises(ValueError, match="taubin"):
        point_loss_and_grad(k, c, H, w, "taubin")


def test_scan_unroll_is_a_speed_knob_only():
    # one grain's pass takes 10 control points per scan iteration, a batch's 4 (scan_unroll);
    # the sums run in the same order either way, so f, its gradient and the pullback are bit for bit equal
    import jax

    from mbgen.serialize.kernel import field_and_gradient_at, field_at, field_pullback, scan_unroll

    rng = np.random.default_rng(5)
    k = jnp.asarray(rng.uniform(0.01, 0.3, (1, 40)), jnp.float32)
    c = jnp.asarray(rng.normal(size=(1, 40, 3)) * 0.4, jnp.float32)
    H = jnp.asarray(rng.normal(size=(1, 2000, 3)), jnp.float32)
    a = jnp.asarray(rng.normal(size=(1, 2000)), jnp.float32)
    assert scan_unroll(k, H) == 10
    assert scan_unroll(jnp.zeros((8, 40)), jnp.zeros((8, 2000, 3))) == 4
    assert scan_unroll(jnp.zeros((8, 8, 40)), jnp.zeros((8, 1, 2000, 3))) == 4  # the GA's population pass
    assert scan_unroll(k, H, 3) == 3
    for fn, args in [(field_at, (k, c, H)), (field_and_gradient_at, (k, c, H)), (field_pullback, (k, c, H, a))]:
        auto = jax.tree.leaves(jax.jit(fn)(*args))
        four = jax.tree.leaves(jax.jit(fn, static_argnames="unroll")(*args, unroll=4))
        assert all(np.array_equal(x, y) for x, y in zip(auto, four)), fn.__name__
    # a scan of one loop trip (n < 20 with unroll 10) was not bit-equal for the field-and-gradient scan
    assert scan_unroll(k[:, :16], H) == 4
    k16, c16 = k[:, :16], c[:, :16]
    auto = jax.jit(field_and_gradient_at)(k16, c16, H)
    four = jax.jit(field_and_gradient_at, static_argnames="unroll")(k16, c16, H, unroll=4)
    assert all(np.array_equal(x, y) for x, y in zip(auto, four))
