"""The hot loop of the fit: metaball field sums over (grains × population × hull points × control points).

`population_fitness` evaluates the GA fitness F(M) = Σ_j w_j (f(H_j) − 1)² (paper Eq. 10) for a
whole population of every grain at once. It is jitted, float32 by default, and scans over chunks
of hull points so peak memory is G·P·chunk·n floats whatever m is. `loss` is the same sum with the
per-point loss of choice: the paper's piecewise Eq. 12, plain MSE (Eq. 10) or a radial residual.

`numpy_fitness` is the plain NumPy reference (a loop over individuals, one broadcast per
individual), the baseline of the benchmark in `mbgen.bench`.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["population_fitness", "population_chunks", "field_at", "field_at_jit", "field_and_gradient_at", "point_loss", "point_losses", "loss", "loss_and_grad", "field_pullback", "point_loss_and_grad", "numpy_fitness", "scan_unroll", "LOSSES", "surface_misfit", "taubin_distance"]

LOSSES = ("piecewise", "mse", "radial", "taubin")
_EPS = 1e-6
# points in one pass (all avatars together) up to which the scans take 10 control points per iteration
_SHORT_PASS = 4000


def _offsets(hx, hy, hz, ci):
    """x, y, z offsets of the points from one control point ci (..., 3), and their squared length:
    the step every scan over control points below begins with."""
    dx = hx - ci[..., 0, None]
    dy = hy - ci[..., 1, None]
    dz = hz - ci[..., 2, None]
    return dx, dy, dz, dx * dx + dy * dy + dz * dz


def scan_unroll(k, H, unroll: int | None = None) -> int:
    """Control points per iteration of the kernels' scans (`lax.scan`'s unroll): `unroll` when given,
    else chosen by the size of one pass, the points of every avatar together (k (..., n), H (..., m, 3)).

    A pass over one grain's hull or polish batch (<= 4,000 points) is so short that the loop's own
    cost per iteration shows (with two threads, their hand-over): 10 control points per iteration cut
    one grain's 300 gradient steps (n = 40) from 187 to 119 ms at 2,000 points and from 317 to 202 ms
    at 4,000, while for 8 grains at once 10 gave 680 -> 623 ms at 2,000 points and 1,122 -> 1,407 ms
    (slower) at 4,000, so longer passes keep 4 (2026-12-18, medians of 10 alternating runs,
    experiments/serialize_ga_vs_nlopt/unroll_ab.py and its README section 2). The sums run in the same order whatever the unroll, and for n >= 20 the results were
    equal bit for bit at every n tried (20-45, 80, 160; a test checks n = 40); with fewer control points
    unroll 10 is one loop trip, which XLA fuses differently (the field-and-gradient scan then differed in
    the last bit at n = 8-19), so those keep 4.
    """
    if unroll is not None:
        return int(unroll)
    size = int(np.prod(jnp.broadcast_shapes(k.shape[:-1] + (1,), H.shape[:-1]), dtype=np.int64))
    return 10 if size <= _SHORT_PASS and k.shape[-1] >= 20 else 4


def field_at(k, centers, H, unroll: int | None = None):
    """f at hull points: k (..., n), centers (..., n, 3), H (..., m, 3) -> (..., m).

    The sum runs as a `lax.scan` over control points, each step one fused elementwise pass over
    the hull points that XLA vectorises along m. Broadcasting a (..., m, n, 3) block and reducing
    over n instead ran ~6x slower on this CPU (and in either layout, (m, n) or (n, m), 6-10x slower
    for the gradient search's steps, 2026-12-18), and a fully unrolled Python loop compiled for over
    a minute under `grad` (both measured while writing this; see `mbgen.bench`). `unroll`: `scan_unroll`.
    """
    hx, hy, hz = H[..., 0], H[..., 1], H[..., 2]

    def body(f, kc):
        ki, ci = kc
        _, _, _, r2 = _offsets(hx, hy, hz, ci)
        return f + ki[..., None] / jnp.maximum(r2, _EPS * _EPS), None

    f0 = jnp.zeros(jnp.broadcast_shapes(k.shape[:-1] + (1,), H.shape[:-1]), k.dtype)
    f, _ = jax.lax.scan(body, f0, (jnp.moveaxis(k, -1, 0), jnp.moveaxis(centers, -2, 0)), unroll=scan_unroll(k, H, unroll))
    return f



# Called outside jit, `field_at`'s `lax.scan` traces a new body function each time and so
# recompiles on every call (0.1–0.25 s each, four per grain fitted alone: measured with
# jax_log_compiles). The jitted wrapper compiles once per shape.
field_at_jit = jax.jit(field_at, static_argnames=("unroll",))


def field_and_gradient_at(k, centers, H, unroll: int | None = None):
    """f and |∇f| at hull points: k (..., n), centers (..., n, 3), H (..., m, 3) -> two (..., m).

    ∇f = Σ_i −2 k_i (x − x_i) / |x − x_i|⁴, summed in the same scan over control points as f.
    """
    f, gx, gy, gz = _field_and_gradient_parts(k, centers, H, unroll)
    return f, jnp.sqrt(gx * gx + gy * gy + gz * gz)


def _field_and_gradient_parts(k, centers, H, unroll: int | None = None):
    """f and the three components of ∇f at H, in one scan over the control points (see above)."""
    hx, hy, hz = H[..., 0], H[..., 1], H[..., 2]

    def body(acc, kc):
        f, gx, gy, gz = acc
        ki, ci = kc
        dx, dy, dz, r2 = _offsets(hx, hy, hz, ci)
        inv = 1.0 / jnp.maximum(r2, _EPS * _EPS)
        t = ki[..., None] * inv
        s = -2.0 * t * inv
        return (f + t, gx + s * dx, gy + s * dy, gz + s * dz), None

    z = jnp.zeros(jnp.broadcast_shapes(k.shape[:-1] + (1,), H.shape[:-1]), k.dtype)
    (f, gx, gy, gz), _ = jax.lax.scan(body, (z, z, z, z), (jnp.moveaxis(k, -1, 0), jnp.moveaxis(centers, -2, 0)),
                                      unroll=scan_unroll(k, H, unroll))
    return f, gx, gy, gz


@partial(jax.jit, static_argnames=("chunk",))
def population_fitness(k, centers, H, w, *, chunk: int = 8):
    """GA fitness of every individual of every grain (paper Eq. 10).

    Parameters
    ----------
    k : array of shape (G, P, n)
    centers : array of shape (G, P, n, 3)
    H : array of shape (G, m, 3)
        Hull points (pad ragged grains with zero-weight points).
    w : array of shape (G, m)
        Per-point weights (0 for padding).
    chunk : int
        Individuals per step of a `lax.map` over the population; peak memory is G·chunk·m floats,
        small enough to stay in cache (chunk = 8 measured fastest on a 2-core CPU).

    Returns
    -------
    F : array of shape (G, P)
    """
    G, P = k.shape[:2]
    kc, cc = population_chunks(k, chunk), population_chunks(centers, chunk)

    def one(kc_cc):
        f = field_at(kc_cc[0], kc_cc[1], H[:, None])  # (G, chunk, m)
        return jnp.sum(w[:, None, :] * (f - 1.0) ** 2, axis=-1)

    F = jax.lax.map(one, (kc, cc))  # (nc, G, chunk)
    return jnp.moveaxis(F, 0, 1).reshape(G, -1)[:, :P]


def population_chunks(x, chunk: int, fill: float = 0.0):
    """x (G, P, ...) -> (ceil(P / chunk), G, chunk, ...): the population cut into chunks of `chunk`
    individuals for `population_fitness`'s `lax.map`, the last chunk padded with `fill`."""
    G, P = x.shape[:2]
    pad = (-P) % chunk
    if pad:
        x = jnp.concatenate([x, jnp.full((G, pad) + x.shape[2:], fill, x.dtype)], axis=1)
    return jnp.moveaxis(x.reshape((G, (P + pad) // chunk, chunk) + x.shape[2:]), 1, 0)


def point_loss(f, kind: str = "piecewise"):
    """Per-point loss ℓ(f).

    'piecewise' is paper Eq. 12: (f−1)² for f ≥ 2, |f−1| for 1 ≤ f < 2, (f−1)² + 1/f − 1 for f < 1
    (f is clamped at a small positive value so a negative-k avatar cannot divide by zero).
    'mse' is (f−1)² (Eq. 10). 'radial' is (f^(-1/2) − 1)², the relative radial miss, which for one
    control point is exactly (|x−c| − r)/r squared.
    """
    if kind == "piecewise":
        fs = jnp.maximum(f, _EPS)
        low = (fs - 1.0) ** 2 + 1.0 / fs - 1.0
        mid = jnp.abs(f - 1.0)
        high = (f - 1.0) ** 2
        return jnp.where(f >= 2.0, high, jnp.where(f >= 1.0, mid, low))
    if kind == "mse":
        return (f - 1.0) ** 2
    if kind == "radial":
        return (jax.lax.rsqrt(jnp.maximum(f, _EPS)) - 1.0) ** 2
    raise ValueError(f"unknown loss '{kind}'; choose one of {LOSSES}")


def point_losses(k, centers, H, kind: str = "piecewise"):
    """ℓ at every hull point, (..., m).

    'taubin' is ((f − 1) / |∇f|)², the squared first-order distance from the point to the f = 1
    surface (Taubin 1991), in fitting-frame lengths. The f-based losses can be lowered by making
    the field steep at H (centres crowding the surface) without moving the surface closer to
    the points; this one measures the surface's miss itself.
    """
    if kind == "taubin":
        return taubin_distance(k, centers, H) ** 2
    return point_loss(field_at(k, centers, H), kind)


def surface_misfit(k, centers, H, N):
    """Where and how the avatar's surface f = 1 misses oriented surface points: per point the
    squared first-order distance ((f − 1) / |∇f|)² (Taubin 1991; fitting-frame lengths²) and the
    normal misfit 1 + ∇f·N / |∇f| (0 when the avatar's outward normal −∇f/|∇f| is N, 2 when it is −N).

    k (..., n), centers (..., n, 3), H (..., m, 3), N (..., m, 3) unit outward normals -> two (..., m).
    Beyond the paper: the f-based losses ask f = 1 at H only, so a smooth avatar that cuts edges
    at the right height costs them nothing; the normal term charges every turned tangent plane.
    """
    f, gx, gy, gz = _field_and_gradient_parts(k, centers, H)
    g = jnp.sqrt(jnp.maximum(gx * gx + gy * gy + gz * gz, _EPS * _EPS))
    dist2 = ((f - 1.0) / g) ** 2
    cos = (gx * N[..., 0] + gy * N[..., 1] + gz * N[..., 2]) / g
    return dist2, 1.0 + cos


def taubin_distance(k, centers, x):
    """Signed first-order distance (f − 1) / |∇f| from x to the surface f = 1 (> 0 inside); (..., B)."""
    f, g = field_and_gradient_at(k, centers, x)
    return (f - 1.0) / jnp.maximum(g, _EPS)


def loss(k, centers, H, w, kind: str = "piecewise"):
    """Σ_j w_j ℓ(f(H_j)) per avatar; k (..., n), centers (..., n, 3), H (..., m, 3), w (..., m)."""
    return jnp.sum(w * point_losses(k, centers, H, kind), axis=-1)


def field_pullback(k, centers, x, a, unroll: int | None = None):
    """The gradient in k and the centres of a loss L that reads the field only through f(x), given
    a = ∂L/∂f at each point: k (..., n), centers (..., n, 3), x (..., B, 3), a (..., B) ->
    (∂L/∂k (..., n), ∂L/∂c (..., n, 3)).

    With f = Σ_i k_i / max(r_i², ε²): ∂L/∂k_i = Σ_b a_b / max(r², ε²) and
    ∂L/∂c_i = Σ_b a_b · 2 k_i (x_b − c_i) / r⁴ (0 where r² ≤ ε², as autodiff of the clamp gives).
    Written out because reverse-mode autodiff through `field_at`'s scan stores the scan's
    per-step residuals and, for the gradient search's 900 small steps per grain, spends most of
    its time in that bookkeeping (1.32 s of a grain's 2.0 s alone, 0.42 s written out: profile_grain.py,
    experiments/serialize_ga_vs_nlopt section 2).
    Each sum is one fused pass over the points per control point.
    """
    hx, hy, hz = x[..., 0], x[..., 1], x[..., 2]

    def body(_, kc):
        ki, ci = kc
        dx, dy, dz, r2 = _offsets(hx, hy, hz, ci)
        inv = 1.0 / jnp.maximum(r2, _EPS * _EPS)
        ai = a * inv
        b = jnp.where(r2 > _EPS * _EPS, ai * inv, 0.0)
        gc = 2.0 * ki[..., None] * jnp.stack([jnp.sum(b * dx, -1), jnp.sum(b * dy, -1), jnp.sum(b * dz, -1)], -1)
        return None, (jnp.sum(ai, -1), gc)

    _, (gk, gc) = jax.lax.scan(body, None, (jnp.moveaxis(k, -1, 0), jnp.moveaxis(centers, -2, 0)),
                               unroll=scan_unroll(k, x, unroll))
    return jnp.moveaxis(gk, 0, -1), jnp.moveaxis(gc, 0, -2)


def point_loss_and_grad(k, centers, H, w, kind: str = "piecewise"):
    """`loss` per avatar (...) and its gradient (∂/∂k (..., n), ∂/∂c (..., n, 3)) for the losses
    that read f only (not 'taubin', which reads ∇f too): ∂ℓ/∂f by autodiff of the elementwise
    ℓ, then `field_pullback`. Equals autodiff of `loss` to float rounding (a test checks)."""
    if kind == "taubin":
        raise ValueError("point_loss_and_grad: the 'taubin' loss reads ∇f; differentiate `loss` instead")
    f = field_at(k, centers, H)
    ell, pull = jax.vjp(lambda ff: point_loss(ff, kind), f)
    (a,) = pull(w)
    return jnp.sum(w * ell, axis=-1), field_pullback(k, centers, H, a)


@partial(jax.jit, static_argnames=("kind",))
def loss_and_grad(k, centers, H, w, kind: str = "piecewise"):
    """Summed loss over a batch of avatars and its gradient with respect to (k, centers)."""
    return jax.value_and_grad(lambda kk, cc: jnp.sum(loss(kk, cc, H, w, kind)), argnums=(0, 1))(k, centers)


def numpy_fitness(k, centers, H) -> np.ndarray:
    """Plain NumPy Eq. 10 for one grain: a loop over individuals (the benchmark baseline).

    k (P, n), centers (P, n, 3), H (m, 3) -> F (P,).
    """
    F = np.empty(len(k))
    for p in range(len(k)):
        d = H[:, None, :] - centers[p][None, :, :]
        r2 = np.sum(d * d, axis=-1)
        f = np.sum(k[p][None, :] / r2, axis=-1)
        F[p] = np.sum((f - 1.0) ** 2)
    return F
