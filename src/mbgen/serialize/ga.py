"""The genetic algorithm of Metaball-Imaging (paper Appendix A.2, Algorithm 1), vectorised over grains.

An individual is n genes; a gene is one control point (k, x, y, z). Each generation:
mutation (each gene of each individual changes with probability C_m: Gaussian steps on k and the
centre; a centre that would leave the hull keeps its old value, k is kept >= 0), crossover (random
pairs of mutants swap the genes after the cut index floor(C_c · n)), evaluation of the fitness
F(M) = Σ_j (f(H_j) − 1)² (Eq. 10) and selection of the fittest N_I of parents + mutants + children.
Everything runs in one `lax.scan` over generations and `vmap` over grains; keys are passed in.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mbgen.serialize.kernel import population_fitness

__all__ = ["GAParams", "inside", "sample_inside", "init_population", "run_ga"]


class GAParams(NamedTuple):
    """GA constants (all from conf/serializer/*.yaml, `ga` block)."""

    population: int  # N_I
    generations: int  # E_ga
    c_m: float  # mutation probability per gene
    c_c: float  # crossover cut as a fraction of n
    sigma_x: float  # mutation step of centres, fitting-frame lengths
    sigma_k: float  # mutation step of k, fitting-frame length²
    k_init_max: float  # initial k ~ U(0, k_init_max)
    chunk: int  # individuals per kernel step


def inside(eq, x, tol: float = 1e-6):
    """Halfspace inside test: eq (F, 4), x (..., 3) -> bool (...)."""
    return jnp.all(x @ eq[:, :3].T + eq[:, 3] <= tol, axis=-1)


def sample_inside(key, eq, lo, hi, shape, tries: int = 32):
    """Uniform points inside a convex hull by rejection from its box; shape + (3,).

    The first accepted of `tries` candidates is taken; the (rare) slot with none accepted gets
    the origin, which is the centroid of the hull points and so inside.
    """
    u = jax.random.uniform(key, (tries,) + tuple(shape) + (3,), minval=lo, maxval=hi)
    ok = inside(eq, u)
    first = jnp.argmax(ok, axis=0)
    pick = jnp.take_along_axis(u, first[None, ..., None], axis=0)[0]
    return jnp.where(jnp.any(ok, axis=0)[..., None], pick, 0.0)


@partial(jax.jit, static_argnames=("n", "p"))
def init_population(key, eq, lo, hi, n: int, p: GAParams, seed_k=None, seed_c=None):
    """N_I random individuals with control points inside the hull (Algorithm 1, step 1).

    With a seed individual (`seed_k` (n,), `seed_c` (n, 3)), it is kept as individual 0 and the
    rest are its mutations (the 'interior' initialisation).
    """
    kk, kc = jax.random.split(key)
    c = sample_inside(kc, eq, lo, hi, (p.population, n))
    k = jax.random.uniform(kk, (p.population, n), minval=0.0, maxval=p.k_init_max)
    if seed_k is not None:
        k0 = jnp.broadcast_to(seed_k, (p.population, n))
        c0 = jnp.broadcast_to(seed_c, (p.population, n, 3))
        k, c = _mutate(key, k0, c0, eq, lo, hi, p)
        k, c = k.at[0].set(seed_k), c.at[0].set(seed_c)
    return k, c


def _mutate(key, k, c, eq, lo, hi, p: GAParams):
    km, kk, kx = jax.random.split(key, 3)
    hit = jax.random.uniform(km, k.shape) < p.c_m
    k2 = jnp.maximum(k + p.sigma_k * jax.random.normal(kk, k.shape), 0.0)
    c2 = jnp.clip(c + p.sigma_x * jax.random.normal(kx, c.shape), lo, hi)
    ok = hit & inside(eq, c2)
    return jnp.where(hit, k2, k), jnp.where(ok[..., None], c2, c)


def _crossover(key, k, c, p: GAParams):
    P, n = k.shape
    perm = jax.random.permutation(key, P)
    # pair perm[2i] with perm[2i+1]; for odd P the last one mates with the first
    partner = jnp.where(jnp.arange(P) % 2 == 0, jnp.roll(perm, -1), jnp.roll(perm, 1))
    mate = jnp.zeros(P, dtype=perm.dtype).at[perm].set(partner)
    cut = int(p.c_c * n)
    tail = jnp.arange(n) >= cut
    k2 = jnp.where(tail, k[mate], k)
    c2 = jnp.where(tail[:, None], c[mate], c)
    return k2, c2


@partial(jax.jit, static_argnames=("p",))
def run_ga(key, H, w, eq, lo, hi, k0, c0, p: GAParams):
    """Run E_ga generations for G grains at once.

    Parameters
    ----------
    key : (G, 2) jax PRNG keys, one per grain (a grain's run depends on its own key only, so it
        fits the same whichever batch it is in)
    H : (G, m, 3) hull points; w : (G, m) weights; eq : (G, F, 4) padded facets; lo, hi : (G, 3)
    k0 : (G, P, n), c0 : (G, P, n, 3) initial populations (see `init_population`)
    p : GAParams (static)

    Returns
    -------
    k : (G, n), c : (G, n, 3)
        Fittest individual of each grain.
    history : (E_ga + 1, G)
        Best fitness per generation (entry 0: initial population).
    """
    G, P = k0.shape[:2]
    F0 = population_fitness(k0, c0, H, w, chunk=p.chunk)

    def step(state, key_g):
        k, c, F = state
        keys = jax.vmap(jax.random.split)(key_g)  # (G, 2, 2)
        km, cm = jax.vmap(_mutate, in_axes=(0, 0, 0, 0, 0, 0, None))(keys[:, 0], k, c, eq, lo[:, None, None], hi[:, None, None], p)
        kx, cx = jax.vmap(_crossover, in_axes=(0, 0, 0, None))(keys[:, 1], km, cm, p)
        kn = jnp.concatenate([km, kx], axis=1)
        cn = jnp.concatenate([cm, cx], axis=1)
        Fn = population_fitness(kn, cn, H, w, chunk=p.chunk)
        kp = jnp.concatenate([k, kn], axis=1)
        cp = jnp.concatenate([c, cn], axis=1)
        Fp = jnp.concatenate([F, Fn], axis=1)
        # NaN fitness (a centre on a hull point) ranks last
        Fp = jnp.where(jnp.isfinite(Fp), Fp, jnp.inf)
        _, best = jax.lax.top_k(-Fp, P)  # elitist: the fittest N_I of parents + offspring
        take = lambda a: jnp.take_along_axis(a, best.reshape(best.shape + (1,) * (a.ndim - 2)), axis=1)
        k, c, F = take(kp), take(cp), jnp.take_along_axis(Fp, best, axis=1)
        return (k, c, F), F[:, 0]

    keys = jnp.moveaxis(jax.vmap(lambda kg: jax.random.split(kg, p.generations))(key), 0, 1)  # (E_ga, G, 2)
    (k, c, F), hist = jax.lax.scan(step, (k0, c0, F0), keys)
    i0 = jnp.argmin(F, axis=1)
    kb = jnp.take_along_axis(k, i0[:, None, None], axis=1)[:, 0]
    cb = jnp.take_along_axis(c, i0[:, None, None, None], axis=1)[:, 0]
    return kb, cb, jnp.concatenate([jnp.min(F0, axis=1)[None], hist], axis=0)
