"""Occupancy polish: a last descent on a soft volume-classification loss (an IoU surrogate).

Beyond the paper. The surface losses (Eq. 10, 12, radial) only ask f = 1 at the hull points; on
edged cobbles their optimum rounds off edges and tips and bridges concave parts, and fitting
them harder does not raise the volume IoU (experiments/serialize_ga_vs_nlopt/README.md). This
polish asks the solid {f ≥ 1} itself to match the grain's occupancy:

- samples: a pool of points in a band around the surface (a hull point plus a uniform offset
  in [−band, band]³) and a fraction uniform over the padded hull box;
- labels: inside when the normal-weighted signed distance to the `neighbours` nearest hull
  points (inverse-distance weights of (q − p)·n_p, the rule of `init.interior_points` averaged
  over a few points so one noisy normal does not flip a label) is negative, and inside the
  convex hull;
- loss: T · mean softplus(−y · log f / T), y = ±1 (logistic regression of the label on log f,
  whose sign is the solid's inside test), plus optionally the radial surface loss;
- Adam with cosine decay, each step on a fresh random batch of the pool: with one fixed batch
  of 4,000 points the fit learns that batch (training error falls, the IoU falls too; measured),
  and evaluating the whole pool every step costs samples / batch times more.

The gradient of the occupancy loss is written out (`occupancy_loss_and_grad`: one scan over
the control points for f, one for ∂/∂k and ∂/∂c) instead of reverse-mode autodiff through the
`field_at` scan, which stores the scan's per-step residuals and ran ~4x slower on this CPU
(0.63 s against 0.13–0.19 s for 300 steps of 4,000 points, one grain; measured while writing this).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.spatial import cKDTree

from mbgen.serialize.hull import Hull, inside_halfspace
from mbgen.serialize.init import outward_normals
from mbgen.serialize.kernel import field_at, field_at_jit, field_pullback, loss, surface_misfit, taubin_distance

__all__ = ["OccParams", "occupancy_params", "occupancy_labels", "pool_area_weights", "smooth_delta", "far_count", "box_iou", "occupancy_loss_and_grad",
           "occupancy_polish"]


class OccParams(NamedTuple):
    """Occupancy-polish constants (conf/serializer/*.yaml, `occupancy` block)."""

    steps: int  # Adam steps; 0: no polish
    lr: float
    temperature: float  # T of the logistic loss, in units of log f
    samples: int  # labelled pool per grain
    batch: int  # pool points per step
    band: float  # half-width of the near-surface sampling cube (fitting frame, unit RMS radius)
    far_fraction: float  # share of the pool drawn uniformly over the padded hull box
    neighbours: int  # hull points whose tangent planes vote on a label
    surface_weight: float  # weight of the radial surface loss added to the occupancy loss
    distance_weight: float = 0.0  # weight of the mean squared distance (f − 1)/|∇f| at the hull points
    normal_weight: float = 0.0  # weight of the mean normal misfit 1 + cos(∇f, N) at the hull points
    surface_batch: int = 500  # hull points per step for those two terms
    area_weight: float = 0.0  # weight of (A_avatar / A_cloud − 1)², both estimated on the pool (0: off)
    area_width: float = 0.02  # width of the smoothed surface delta of that estimate (fitting frame)
    area_batch: int = 2000  # pool points per step for the area estimate


def occupancy_params(o) -> OccParams:
    """The `occupancy` block of a serializer config (`mbgen.config.OccupancyConfig`), checked;
    steps = 0 when it is disabled."""
    p = OccParams(int(o.steps) if bool(o.enabled) else 0, float(o.lr), float(o.temperature), int(o.samples),
                  int(o.batch), float(o.band), float(o.far_fraction), int(o.neighbours), float(o.surface_weight),
                  float(o.distance_weight), float(o.normal_weight), int(o.surface_batch),
                  float(o.area_weight), float(o.area_width), int(o.area_batch))
    checks = [
        (p.steps >= 0, f"serializer.occupancy.steps must be >= 0; got {p.steps}"),
        (p.lr > 0, f"serializer.occupancy.lr must be > 0; got {p.lr}"),
        (p.temperature > 0, f"serializer.occupancy.temperature must be > 0; got {p.temperature}"),
        (p.samples >= 1, f"serializer.occupancy.samples must be >= 1; got {p.samples}"),
        (1 <= p.batch <= p.samples,
         f"serializer.occupancy.batch must be between 1 and samples ({p.samples}); got {p.batch}"),
        (p.band > 0, f"serializer.occupancy.band must be > 0 (fitting-frame length); got {p.band}"),
        (0 <= p.far_fraction <= 1, f"serializer.occupancy.far_fraction must be in [0, 1]; got {p.far_fraction}"),
        (p.neighbours >= 1, f"serializer.occupancy.neighbours must be >= 1; got {p.neighbours}"),
        (p.surface_weight >= 0, f"serializer.occupancy.surface_weight must be >= 0; got {p.surface_weight}"),
        (p.distance_weight >= 0, f"serializer.occupancy.distance_weight must be >= 0; got {p.distance_weight}"),
        (p.normal_weight >= 0, f"serializer.occupancy.normal_weight must be >= 0; got {p.normal_weight}"),
        (p.surface_batch >= 1, f"serializer.occupancy.surface_batch must be >= 1; got {p.surface_batch}"),
        (p.area_weight >= 0, f"serializer.occupancy.area_weight must be >= 0; got {p.area_weight}"),
        (p.area_width > 0, f"serializer.occupancy.area_width must be > 0 (fitting-frame length); got {p.area_width}"),
        (1 <= p.area_batch <= p.samples,
         f"serializer.occupancy.area_batch must be between 1 and samples ({p.samples}); got {p.area_batch}"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ValueError(msg)
    return p


def occupancy_labels(hull: Hull, *, samples: int, band: float, far_fraction: float = 0.2, neighbours: int = 8,
                     rng: np.random.Generator | int = 0, return_distance: bool = False):
    """Sample points around a grain and label them inside (+1) or outside (−1) from the normals.

    Parameters
    ----------
    hull : Hull
        Its points and (outward, or estimated) normals define the surface; fitting frame.
    samples : int
        Pool size.
    band : float
        Near-surface points are a random hull point plus a uniform offset in [−band, band]³.
    far_fraction : float
        Share of the pool uniform over the hull box padded by 5 % per side.
    neighbours : int
        Tangent planes of this many nearest hull points vote (inverse-distance weights).
    rng : numpy Generator or int

    Returns
    -------
    q : ndarray of shape (samples, 3), float32
    y : ndarray of shape (samples,), float32, +1 inside, −1 outside
    sd : ndarray of shape (samples,), float32, only with `return_distance`
        The vote itself: the weighted signed distance to the neighbours' tangent planes (< 0
        inside), a signed-distance field of the cloud that keeps its edges.
    """
    rng = np.random.default_rng(rng)
    H = hull.points
    nrm = outward_normals(hull)
    n_far = far_count(samples, far_fraction)
    near = H[rng.integers(len(H), size=samples - n_far)] + rng.uniform(-band, band, size=(samples - n_far, 3))
    pad = 0.05 * (hull.hi - hull.lo)
    q = np.concatenate([near, rng.uniform(hull.lo - pad, hull.hi + pad, size=(n_far, 3))])
    kk = min(neighbours, len(H))
    # the query on every core of this process: the same neighbours, in less time
    d, j = cKDTree(H).query(q, k=kk, workers=-1)
    d, j = d.reshape(len(q), kk), j.reshape(len(q), kk)
    wgt = 1.0 / np.maximum(d, 1e-9)
    sd = np.sum(wgt * np.sum((q[:, None, :] - H[j]) * nrm[j], axis=-1), axis=1) / np.sum(wgt, axis=1)
    y = np.where(sd < 0, 1.0, -1.0)
    # outside the convex hull is outside whatever the normals say (tested only where they say in)
    ins = np.flatnonzero(y > 0)
    y[ins[~inside_halfspace(hull.equations, q[ins], tol=1e-9)]] = -1.0
    if return_distance:
        return q.astype(np.float32), y.astype(np.float32), sd.astype(np.float32)
    return q.astype(np.float32), y.astype(np.float32)


def smooth_delta(x, width):
    """Gaussian of standard deviation `width`, unit integral: a smoothed surface delta δ(x)."""
    return jnp.exp(-0.5 * (x / width) ** 2) / (np.sqrt(2.0 * np.pi) * width)


def pool_area_weights(hull: Hull, q: np.ndarray, sd: np.ndarray, *, band: float, far_fraction: float,
                      width: float) -> tuple[np.ndarray, float]:
    """Importance weights of an `occupancy_labels` pool for volume integrals, and the cloud's area.

    The pool's density is known: (1 − far_fraction) · (hull points within L∞ distance `band`) /
    (m (2 band)³) plus far_fraction / (padded box volume). With a_q = 1 / density(q), the mean of
    a_q g(q) over pool points estimates ∫ g dV, and by the co-area formula ∫ δ(d(x)) dV is the
    area of the surface d = 0 when d is a signed distance (|∇d| = 1). Returns a (S,) float32 and
    the cloud's area ≈ mean a_q δ(sd_q) with the tangent-plane distance sd, so that the avatar's
    area, estimated alike from its own distance, is compared with it on the same points.
    """
    H = hull.points
    cnt = np.array([len(x) for x in cKDTree(H).query_ball_point(np.asarray(q, np.float64), r=band, p=np.inf)])
    pad = 0.05 * (hull.hi - hull.lo)
    lo, hi = hull.lo - pad, hull.hi + pad
    in_box = np.all((q >= lo) & (q <= hi), axis=1)
    dens = (1.0 - far_fraction) * cnt / (len(H) * (2.0 * band) ** 3) + far_fraction * in_box / float(np.prod(hi - lo))
    a = np.where(dens > 0, 1.0 / np.maximum(dens, 1e-30), 0.0)
    area = float(np.mean(a * np.asarray(smooth_delta(np.asarray(sd, np.float64), width))))
    return a.astype(np.float32), area


def far_count(samples: int, far_fraction: float) -> int:
    """How many of a pool's points are the uniform ones over the box (the last of `occupancy_labels`' rows)."""
    return int(round(samples * far_fraction))


def box_iou(k, c, q, y):
    """Volume IoU of the solid {f ≥ 1} with the labelled inside, estimated on points q (..., B, 3)
    uniform over the box, labels y (..., B) = ±1; k (..., n), c (..., n, 3) -> (...)."""
    a, b = field_at_jit(k, c, q) >= 1.0, y > 0
    return jnp.sum(a & b, axis=-1) / jnp.maximum(jnp.sum(a | b, axis=-1), 1)


def occupancy_loss_and_grad(k, c, q, y, temperature: float, unroll: int | None = None):
    """Per-grain occupancy loss T · mean softplus(−y · log f / T) and its exact gradient in k and c.

    k (..., n), c (..., n, 3), q (..., B, 3), y (..., B) -> loss (...), (∂/∂k (..., n), ∂/∂c (..., n, 3)).
    a = ∂L/∂f at each point (0 where f is clamped at 1e−30), pulled back to k and c by
    `mbgen.serialize.kernel.field_pullback`.
    """
    T = temperature
    f = field_at(k, c, q, unroll=unroll)
    fm = jnp.maximum(f, 1e-30)
    z = -y * jnp.log(fm) / T
    per = T * jnp.mean(jax.nn.softplus(z), axis=-1)
    a = jnp.where(f > 1e-30, -y * jax.nn.sigmoid(z) / (q.shape[-2] * fm), 0.0)
    return per, field_pullback(k, c, q, a, unroll=unroll)


@partial(jax.jit, static_argnames=("p",))
def occupancy_polish(k, c, Q, y, H, w, keys, p: OccParams, N=None, A=None, area=None):
    """`p.steps` Adam steps on the occupancy loss for G grains at once.

    Parameters
    ----------
    k : (G, n), c : (G, n, 3)
        Start (the calibrated gradient-search result), fitting frame.
    Q : (G, S, 3), y : (G, S)
        Labelled pools (`occupancy_labels`).
    H : (G, m, 3), w : (G, m)
        Hull points and weights, for the optional surface term.
    keys : (G, 2) uint32
        One PRNG key per grain: the batches a grain draws do not depend on its neighbours.
    p : OccParams
    N : (G, m, 3) or None
        Outward unit normals at H, for the distance and normal terms (`kernel.surface_misfit`).
    A : (G, S) or None, area : (G,) or None
        The pool's importance weights and the cloud's area (`pool_area_weights`), for the area term.

    Returns
    -------
    k, c, history : (steps, G) loss per step
    """
    opt = optax.adam(optax.cosine_decay_schedule(p.lr, max(p.steps, 1)))
    wn = w / jnp.sum(w, axis=-1, keepdims=True)
    T = p.temperature

    def surface(params):
        per = p.surface_weight * loss(params[0], params[1], H, wn, "radial")
        return jnp.sum(per), per

    use_misfit = N is not None and (p.distance_weight > 0 or p.normal_weight > 0)

    def misfit(params, j):
        Hb = jnp.take_along_axis(H, j[..., None], axis=1)
        Nb = jnp.take_along_axis(N, j[..., None], axis=1)
        Nb = Nb / jnp.maximum(jnp.linalg.norm(Nb, axis=-1, keepdims=True), 1e-12)
        wb = jnp.take_along_axis(w, j, axis=1)
        wb = wb / jnp.maximum(jnp.sum(wb, axis=-1, keepdims=True), 1e-12)
        d2, nm = surface_misfit(params[0], params[1], Hb, Nb)
        per = jnp.sum(wb * (p.distance_weight * d2 + p.normal_weight * nm), axis=-1)
        return jnp.sum(per), per

    use_area = A is not None and p.area_weight > 0

    def area_term(params, ia):
        qa = jnp.take_along_axis(Q, ia[..., None], axis=1)
        aa = jnp.take_along_axis(A, ia, axis=1)
        est = jnp.mean(aa * smooth_delta(taubin_distance(params[0], params[1], qa), p.area_width), axis=-1)
        per = p.area_weight * (est / area - 1.0) ** 2
        return jnp.sum(per), per

    def step(state, xs):
        step_keys, idx = xs
        params, ost = state
        if use_area:
            akeys = jax.vmap(lambda kk: jax.random.fold_in(kk, 11))(step_keys)
            ia = jax.vmap(lambda kk: jax.random.randint(kk, (p.area_batch,), 0, Q.shape[1]))(akeys)
        if use_misfit:
            jkeys = jax.vmap(lambda kk: jax.random.fold_in(kk, 7))(step_keys)
            j = jax.vmap(lambda kk: jax.random.randint(kk, (min(p.surface_batch, H.shape[1]),), 0, H.shape[1]))(jkeys)
        q = jnp.take_along_axis(Q, idx[..., None], axis=1)
        yy = jnp.take_along_axis(y, idx, axis=1)
        per, g = occupancy_loss_and_grad(params[0], params[1], q, yy, T)
        if p.surface_weight > 0:
            (_, per_s), g_s = jax.value_and_grad(surface, has_aux=True)(params)
            per, g = per + per_s, jax.tree.map(jnp.add, g, g_s)
        if use_misfit:
            (_, per_m), g_m = jax.value_and_grad(misfit, has_aux=True)(params, j)
            per, g = per + per_m, jax.tree.map(jnp.add, g, g_m)
        if use_area:
            (_, per_a), g_a = jax.value_and_grad(area_term, has_aux=True)(params, ia)
            per, g = per + per_a, jax.tree.map(jnp.add, g, g_a)
        g = jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
        upd, ost = opt.update(g, ost, params)
        return (optax.apply_updates(params, upd), ost), per

    step_keys = jax.vmap(lambda kk: jax.random.split(kk, p.steps))(keys)  # (G, steps, 2)
    # every step's batch of pool points drawn before the loop in one vectorised call: the same
    # indices as drawing them step by step inside it, in a fifth of the time (one grain's 300
    # batches of 4,000: 34 -> 7 ms, of a ~0.15-0.25 s polish; 2026-12-24, experiments/bench)
    idx = jax.vmap(jax.vmap(lambda kk: jax.random.randint(kk, (p.batch,), 0, Q.shape[1])))(step_keys)  # (G, steps, batch)
    params = (k, c)
    (params, _), hist = jax.lax.scan(step, (params, opt.init(params)),
                                     (jnp.moveaxis(step_keys, 1, 0), jnp.moveaxis(idx, 1, 0)))
    return params[0], params[1], hist
