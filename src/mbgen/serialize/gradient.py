"""Gradient search with anomaly cleaning (paper Appendix A.3, Algorithm 2), vectorised over grains.

Two rounds of E_gs full-batch steps on the loss (the paper's piecewise Eq. 12 by default), with
anomaly cleaning between them: a control point outside the hull ('overflow') or with k < 0
('sign abnormality') gets k = 0. Plain gradient descent M <- M − η ∇L (Eq. 11) as in the paper,
or Adam (optax) as an option.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from mbgen.serialize.ga import inside
from mbgen.serialize.kernel import field_at, loss, point_loss_and_grad

__all__ = ["GSParams", "descend", "gradient_search", "switch_off_stray_points"]


class GSParams(NamedTuple):
    """Gradient-search constants (conf/serializer/*.yaml, `gs` block)."""

    steps: int  # E_gs, per round
    lr: float  # η
    optimizer: str  # "sgd" (paper) or "adam"
    loss: str  # "piecewise" (Eq. 12), "mse" (Eq. 10) or "radial"
    reduction: str  # "sum" (paper: Σ over H) or "mean"
    rounds: int  # 2 in the paper
    schedule: str = "constant"  # "constant" (paper) or "cosine" decay to 0 over each round
    offset: float = 0.0  # off-surface constraint points at H ± offset · normal (fitting frame); 0: none
    offset_weight: float = 1.0  # weight of their hinge loss relative to the surface loss


def switch_off_stray_points(k, c, eq):
    """k = 0 where the control point is outside the hull or k < 0; k (..., n), c (..., n, 3), eq (..., F, 4)."""
    ok = jax.vmap(inside)(eq, c) if k.ndim == 2 else inside(eq, c)
    return jnp.where(ok & (k >= 0), k, 0.0)


def _optimizer(p: GSParams):
    if p.schedule == "constant":
        lr = p.lr
    elif p.schedule == "cosine":
        # a decaying step lets Adam settle: at a constant step the loss climbs back up after a few
        # hundred steps on the real stones (measured: 800 steps fit worse than 400)
        lr = optax.cosine_decay_schedule(p.lr, max(p.steps, 1))
    else:
        raise ValueError(f"gs.schedule must be 'constant' or 'cosine', got '{p.schedule}'")
    if p.optimizer == "sgd":
        return optax.sgd(lr)
    if p.optimizer == "adam":
        return optax.adam(lr)
    raise ValueError(f"gs.optimizer must be 'sgd' or 'adam', got '{p.optimizer}'")


def _offset_loss(k, c, Hin, Hout, wn):
    """Hinge on the radial residual r = f^(-1/2) − 1: points a step inside (Hin) should have
    f ≥ 1 (r ≤ 0), points a step outside (Hout) f ≤ 1 (r ≥ 0). Off-surface constraints as in
    implicit-surface fitting (Turk & O'Brien 2002; Carr et al. 2001): they fix which side of H
    is solid, which the surface loss alone does not."""
    r_in = jax.lax.rsqrt(jnp.maximum(field_at(k, c, Hin), 1e-12)) - 1.0
    r_out = jax.lax.rsqrt(jnp.maximum(field_at(k, c, Hout), 1e-12)) - 1.0
    return jnp.sum(wn * (jnp.maximum(r_in, 0.0) ** 2 + jnp.minimum(r_out, 0.0) ** 2), axis=-1)


@partial(jax.jit, static_argnames=("p",))
def descend(k, c, H, w, p: GSParams, N=None):
    """E_gs steps of the chosen optimiser for G grains: k (G, n), c (G, n, 3) -> (k, c, losses (E_gs, G)).

    N : (G, m, 3) outward unit normals at H, used when p.offset > 0.
    """
    opt = _optimizer(p)
    wn = w / jnp.sum(w, axis=-1, keepdims=True) if p.reduction == "mean" else w
    use_offset = p.offset > 0 and N is not None
    if use_offset:
        Hin, Hout = H - p.offset * N, H + p.offset * N

    def total(params):
        per = loss(params[0], params[1], H, wn, p.loss)
        if use_offset:
            per = per + p.offset_weight * _offset_loss(params[0], params[1], Hin, Hout, wn)
        return jnp.sum(per), per

    def grad(params):
        if use_offset or p.loss == "taubin":
            (_, per), g = jax.value_and_grad(total, has_aux=True)(params)
            return per, g
        # the f-only losses: the gradient written out (`point_loss_and_grad`), several times
        # faster than autodiff through the field's scan for these many small steps
        return point_loss_and_grad(params[0], params[1], H, wn, p.loss)

    def step(state, _):
        params, ost = state
        per, g = grad(params)
        # a centre on a hull point gives an infinite gradient: skip that update, do not poison M
        g = jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
        upd, ost = opt.update(g, ost, params)
        return (optax.apply_updates(params, upd), ost), per

    params = (k, c)
    (params, _), hist = jax.lax.scan(step, (params, opt.init(params)), None, length=p.steps)
    return params[0], params[1], hist


def gradient_search(k, c, H, w, eq, p: GSParams, *, clean_end: bool = True, N=None):
    """Algorithm 2: `rounds` rounds of `descend` with anomaly cleaning between them.

    Parameters
    ----------
    k : (G, n), c : (G, n, 3)
        Start (the GA result).
    H : (G, m, 3), w : (G, m), eq : (G, F, 4)
    p : GSParams
    clean_end : bool
        Also clean after the last round. Not in the paper, but an avatar file may not hold k < 0.

    Returns
    -------
    k, c, history : (rounds · E_gs, G) loss per step
    """
    hist = []
    for r in range(p.rounds):
        if r > 0:
            k = switch_off_stray_points(k, c, eq)
        k, c, h = descend(k, c, H, w, p, N)
        hist.append(h)
    if clean_end:
        k = switch_off_stray_points(k, c, eq)
    return k, c, jnp.concatenate(hist, axis=0) if hist else jnp.zeros((0, k.shape[0]))
