"""mbgen.serialize.ga: the GA's sampling, operators and elitist loop on a sphere's hull."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbgen.serialize.ga import GAParams, _crossover, _mutate, init_population, inside, run_ga, sample_inside
from mbgen.serialize.hull import prepare_hull
from mbgen.serialize.kernel import population_fitness

# small enough that each jitted function compiles in a second or two
P = GAParams(population=12, generations=15, c_m=0.3, c_c=0.5, sigma_x=0.1, sigma_k=0.05, k_init_max=0.3, chunk=4)
N = 4


def _sphere_hull(r=1.0, n=300, seed=0):
    x = np.random.default_rng(seed).normal(size=(n, 3))
    return prepare_hull(r * x / np.linalg.norm(x, axis=1, keepdims=True), m=n, normalise=False, rng=0)


@pytest.fixture(scope="module")
def hull():
    return _sphere_hull()


def _arrays(h):
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return f32(h.points), f32(np.ones(h.m)), f32(h.equations), f32(h.lo), f32(h.hi)


def _in_facets(h, x, tol=1e-5):
    """Inside test straight from the facet equations a·x + b <= 0, in float64."""
    x = np.asarray(x, np.float64)
    return np.all(x @ h.equations[:, :3].T + h.equations[:, 3] <= tol, axis=-1)


def test_inside_matches_the_hull_facets(hull, rng):
    x = rng.uniform(-1.2, 1.2, size=(2000, 3))
    got = np.asarray(inside(jnp.asarray(hull.equations), jnp.asarray(x)))
    np.testing.assert_array_equal(got, hull.contains(x))
    assert 0.2 < got.mean() < 0.5  # both answers occur (a unit ball fills 52 % of its box, the hull less)


def test_sample_inside_is_inside_and_seeded(hull):
    _, _, eq, lo, hi = _arrays(hull)
    a = np.asarray(sample_inside(jax.random.key(0), eq, lo, hi, (5, 7)))
    b = np.asarray(sample_inside(jax.random.key(0), eq, lo, hi, (5, 7)))
    c = np.asarray(sample_inside(jax.random.key(1), eq, lo, hi, (5, 7)))
    assert a.shape == (5, 7, 3)
    assert _in_facets(hull, a).all()
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # uniform in the ball: the mean radius of uniform points in a unit ball is 3/4
    many = np.asarray(sample_inside(jax.random.key(2), eq, lo, hi, (4000,)))
    assert np.linalg.norm(many, axis=1).mean() == pytest.approx(0.75, abs=0.03)


def test_init_population_is_inside_and_bounded(hull):
    _, _, eq, lo, hi = _arrays(hull)
    k, c = init_population(jax.random.key(3), eq, lo, hi, N, P)
    k, c = np.asarray(k), np.asarray(c)
    assert k.shape == (P.population, N) and c.shape == (P.population, N, 3)
    assert ((k >= 0) & (k <= P.k_init_max)).all()
    assert _in_facets(hull, c).all()


def test_init_population_keeps_the_seed_individual_first(hull):
    _, _, eq, lo, hi = _arrays(hull)
    sk = jnp.full(N, 0.2, jnp.float32)
    sc = jnp.asarray([[0.3, 0, 0], [-0.3, 0, 0], [0, 0.3, 0], [0, 0, -0.3]], jnp.float32)
    k, c = init_population(jax.random.key(4), eq, lo, hi, N, P, sk, sc)
    k, c = np.asarray(k), np.asarray(c)
    np.testing.assert_array_equal(k[0], sk)
    np.testing.assert_array_equal(c[0], sc)
    # the rest are mutations of it: inside the hull, k >= 0, and some genes changed
    assert _in_facets(hull, c).all() and (k >= 0).all()
    assert not np.allclose(k[1:], sk)


def test_mutation_respects_the_bounds(hull):
    _, _, eq, lo, hi = _arrays(hull)
    # centres near the surface and k near 0, with big steps: many proposals leave the hull or go negative
    p = P._replace(c_m=1.0, sigma_x=0.5, sigma_k=0.5)
    c0 = jnp.asarray(0.95 * hull.points[:200].reshape(50, 4, 3), jnp.float32)
    k0 = jnp.full((50, 4), 0.01, jnp.float32)
    k, c = _mutate(jax.random.key(5), k0, c0, eq, lo, hi, p)
    k, c = np.asarray(k), np.asarray(c)
    assert (k >= 0).all() and (k == 0).any()  # clamped at 0, not left negative
    assert _in_facets(hull, c).all()
    assert ((c >= np.asarray(lo) - 1e-6) & (c <= np.asarray(hi) + 1e-6)).all()
    moved = np.any(c != np.asarray(c0), axis=-1)
    assert 0 < moved.mean() < 1  # some proposals accepted, the ones that left the hull kept their old centre
    # C_m = 0: nothing changes
    k2, c2 = _mutate(jax.random.key(5), k0, c0, eq, lo, hi, P._replace(c_m=0.0))
    np.testing.assert_array_equal(np.asarray(k2), np.asarray(k0))
    np.testing.assert_array_equal(np.asarray(c2), np.asarray(c0))


@pytest.mark.parametrize("population", [12, 11])
def test_crossover_swaps_tails_between_mates(population):
    n = 6
    p = P._replace(population=population, c_c=0.5)
    # every gene carries its parent's id, so a child shows where each gene came from
    k = jnp.repeat(jnp.arange(population, dtype=jnp.float32)[:, None], n, axis=1)
    c = jnp.repeat(k[..., None], 3, axis=-1)
    k2, c2 = _crossover(jax.random.key(6), k, c, p)
    k2, c2 = np.asarray(k2), np.asarray(c2)
    cut = int(p.c_c * n)
    # head from the individual itself, tail all from one mate (another individual)
    np.testing.assert_array_equal(k2[:, :cut], np.asarray(k)[:, :cut])
    mate = k2[:, cut].astype(int)
    np.testing.assert_array_equal(k2[:, cut:], np.repeat(mate[:, None], n - cut, axis=1))
    assert (mate != np.arange(population)).all()
    np.testing.assert_array_equal(c2, np.repeat(k2[..., None], 3, axis=-1))  # centres travel with their k
    if population % 2 == 0:
        np.testing.assert_array_equal(mate[mate], np.arange(population))  # pairs: the mate's mate is oneself


@pytest.fixture(scope="module")
def ga_run(hull):
    """One GA run on two grains: the unit sphere and a sphere of radius 1.5."""
    big = _sphere_hull(1.5, seed=1)
    arrs = [_arrays(h) for h in (hull, big)]
    H, w, eq, lo, hi = (jnp.stack(a) for a in zip(*arrs))
    keys = jax.random.split(jax.random.key(7), 2)
    pops = [init_population(jax.random.key(8 + i), arrs[i][2], arrs[i][3], arrs[i][4], N, P) for i in range(2)]
    k0, c0 = (jnp.stack(a) for a in zip(*pops))
    kb, cb, hist = run_ga(keys, H, w, eq, lo, hi, k0, c0, P)
    return dict(hulls=(hull, big), H=H, w=w, eq=eq, lo=lo, hi=hi, keys=keys, k0=k0, c0=c0, kb=kb, cb=cb, hist=np.asarray(hist))


def test_ga_best_fitness_never_gets_worse_and_beats_the_start(ga_run):
    hist = ga_run["hist"]
    assert hist.shape == (P.generations + 1, 2)
    assert np.all(np.diff(hist, axis=0) <= 1e-6 * hist[:-1])  # elitism: the best is always kept
    F0 = np.asarray(population_fitness(ga_run["k0"], ga_run["c0"], ga_run["H"], ga_run["w"], chunk=P.chunk))
    np.testing.assert_allclose(hist[0], F0.min(axis=1), rtol=1e-6)  # entry 0 is the initial population's best
    assert (hist[-1] < 0.5 * hist[0]).all()


def test_ga_returns_its_best_individual_inside_the_hull(ga_run):
    kb, cb = ga_run["kb"], ga_run["cb"]
    assert kb.shape == (2, N) and cb.shape == (2, N, 3)
    F = np.asarray(population_fitness(kb[:, None], cb[:, None], ga_run["H"], ga_run["w"], chunk=1))[:, 0]
    np.testing.assert_allclose(F, ga_run["hist"][-1], rtol=1e-5)
    assert (np.asarray(kb) >= 0).all()
    for h, c in zip(ga_run["hulls"], np.asarray(cb)):
        assert _in_facets(h, c).all()


def test_ga_grain_depends_only_on_its_own_key(ga_run):
    """Grain 1 run alone gives what it gave in the batch of two (so batching does not change a fit)."""
    g = ga_run
    one = lambda a: a[1:]
    kb, cb, hist = run_ga(one(g["keys"]), one(g["H"]), one(g["w"]), one(g["eq"]), one(g["lo"]), one(g["hi"]),
                          one(g["k0"]), one(g["c0"]), P)
    np.testing.assert_allclose(np.asarray(kb), np.asarray(g["kb"][1:]), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.asarray(cb), np.asarray(g["cb"][1:]), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.asarray(hist), g["hist"][:, 1:], rtol=1e-5)
