"""NLopt on the Metaball-Imaging objective: a global alternative to the GA, and a local polish.

The decision vector is (k_1..k_n, x_1, y_1, z_1, ..., x_n, y_n, z_n) in the fitting frame. Bounds:
centres in the hull's box, k in [0, k_max_factor] (the frame's length is the RMS radius, so k of
one sphere filling the grain is ~1; k_max_factor bounds one control point's sphere). The global
stage minimises the GA fitness Eq. 10; the polish minimises the gradient-search loss (Eq. 12 by
default). Gradients, where the algorithm uses them (LD_*, G_MLSL_LDS's local), come from JAX.
"""

from __future__ import annotations

import time
from functools import partial

import jax
import jax.numpy as jnp
import nlopt
import numpy as np

from mbgen.serialize.hull import Hull
from mbgen.serialize.kernel import point_loss_and_grad, point_losses

__all__ = ["GLOBAL_ALGORITHMS", "LOCAL_ALGORITHMS", "nlopt_global", "nlopt_polish", "algorithm_id"]

GLOBAL_ALGORITHMS = ("GN_CRS2_LM", "GN_ISRES", "GN_ESCH", "G_MLSL_LDS")
LOCAL_ALGORITHMS = ("LD_LBFGS", "LN_BOBYQA", "LD_MMA", "LN_COBYLA")


def algorithm_id(name: str, allowed=GLOBAL_ALGORITHMS + LOCAL_ALGORITHMS) -> int:
    """NLopt's integer code of an algorithm name; a clear error for unknown names."""
    if name not in allowed or not hasattr(nlopt, name):
        raise ValueError(f"unknown NLopt algorithm '{name}'; choose one of {', '.join(allowed)}")
    return getattr(nlopt, name)


@partial(jax.jit, static_argnames="kind")
def _value_and_grad(x, H, kind: str):
    """Objective and gradient at x; H is an argument, not a constant, so grains with the same m share one compile.

    The f-only losses take the gradient search's written-out gradient (`point_loss_and_grad`,
    not autodiff through the field's scan); 'taubin' reads ∇f and keeps autodiff."""
    n = x.shape[0] // 4
    if kind != "taubin":
        m = H.shape[0]
        w = jnp.ones(m, x.dtype) if kind == "fitness" else jnp.full(m, 1.0 / m, x.dtype)
        v, (gk, gc) = point_loss_and_grad(x[:n], x[n:].reshape(n, 3), H, w, "mse" if kind == "fitness" else kind)
        return v, jnp.concatenate([gk, gc.reshape(-1)])

    def f(x):
        k, c = x[:n], x[n:].reshape(n, 3)
        return jnp.sum(point_losses(k, c, H, kind)) / H.shape[0]

    return jax.value_and_grad(f)(x)


def _objective(H, kind: str):
    Hj = jnp.asarray(H, jnp.float32)
    return lambda x: _value_and_grad(x, Hj, kind)


def _pack(k, c):
    return np.concatenate([np.asarray(k, np.float64), np.asarray(c, np.float64).ravel()])


def _unpack(x):
    n = len(x) // 4
    return x[:n], x[n:].reshape(n, 3)


def _bounds(hull: Hull, n: int, k_max: float):
    lo = np.concatenate([np.zeros(n), np.tile(hull.lo, n)])
    hi = np.concatenate([np.full(n, k_max), np.tile(hull.hi, n)])
    return lo, hi


def _run(opt, fg, x0, lo, hi):
    evals, hist, best = [0], [], [np.clip(x0, lo, hi), np.inf]

    def obj(x, grad):
        v, g = fg(jnp.asarray(x, jnp.float32))
        v = float(v)
        if not np.isfinite(v):
            v = 1e30
        if grad.size > 0:
            g = np.asarray(g, np.float64)
            grad[:] = np.where(np.isfinite(g), g, 0.0)
        evals[0] += 1
        if v < best[1]:
            best[0], best[1] = np.array(x, copy=True), v
        hist.append(min(v, hist[-1]) if hist else v)
        return v

    opt.set_min_objective(obj)
    opt.set_lower_bounds(lo)
    opt.set_upper_bounds(hi)
    x0 = np.clip(x0, lo, hi)
    try:
        opt.optimize(x0)
    except (nlopt.RoundoffLimited, RuntimeError, ValueError):
        pass  # NLopt stops with an exception on round-off or a forced stop; the best point is kept
    return best[0], evals[0], np.asarray(hist)


def nlopt_global(hull: Hull, *, n: int, algorithm: str = "GN_CRS2_LM", local: str = "LD_LBFGS", maxeval: int = 4000,
                 maxtime: float = 0.0, k_max_factor: float = 0.1, k0=None, c0=None, seed: int = 0):
    """NLopt global search on the GA fitness (Eq. 10) for one grain (fitting frame).

    Parameters
    ----------
    hull : Hull
    n : int
        Control points.
    algorithm : str
        One of `GLOBAL_ALGORITHMS`; `local` is G_MLSL_LDS's local optimiser (`LOCAL_ALGORITHMS`).
    maxeval : int
        Objective evaluations.
    maxtime : float
        Wall-clock limit in seconds of the search, compiles excluded (0: none).
    k_max_factor : float
        Upper bound of k (the frame's length is the RMS radius).
    k0, c0 : start point (n,), (n, 3); random inside the box when None
    seed : int
        NLopt's random seed (its only random state: nlopt.srand).

    Returns
    -------
    k (n,), c (n, 3), info {evals, seconds, objective, history}
    """
    n = int(n)
    alg = algorithm_id(str(algorithm), GLOBAL_ALGORITHMS)
    k_max = float(k_max_factor)
    lo, hi = _bounds(hull, n, k_max)
    rng = np.random.default_rng(seed)
    if k0 is None:
        x0 = rng.uniform(lo, hi)
    else:
        x0 = _pack(k0, c0)
    nlopt.srand(int(seed))
    opt = nlopt.opt(alg, 4 * n)
    if str(algorithm) == "G_MLSL_LDS":
        inner = nlopt.opt(algorithm_id(str(local), LOCAL_ALGORITHMS), 4 * n)
        inner.set_maxeval(max(int(maxeval) // 10, 10))
        opt.set_local_optimizer(inner)
    if str(algorithm) == "GN_CRS2_LM":
        opt.set_population(max(10 * (4 * n + 1), 20))
    opt.set_maxeval(int(maxeval))
    if float(maxtime) > 0:
        opt.set_maxtime(float(maxtime))
    fg = _objective(hull.points, "fitness")
    # compile before NLopt's clock starts: `maxtime` (the wall-time budget) is for the search
    jax.block_until_ready(fg(jnp.asarray(np.clip(x0, lo, hi), jnp.float32)))
    t0 = time.perf_counter()
    x, evals, hist = _run(opt, fg, x0, lo, hi)
    k, c = _unpack(np.asarray(x))
    return k, c, {"evals": evals, "seconds": time.perf_counter() - t0, "objective": float(hist.min()) if len(hist) else np.nan,
                  "history": hist}


def nlopt_polish(hull: Hull, k, c, *, local: str = "LD_LBFGS", k_max_factor: float = 0.1, maxeval: int = 200,
                 loss: str = "radial"):
    """Local NLopt polish (`local`, one of `LOCAL_ALGORITHMS`) of the gradient-search `loss` from (k, c)
    in at most `maxeval` evaluations; fitting frame."""
    n = len(k)
    alg = algorithm_id(str(local), LOCAL_ALGORITHMS)
    lo, hi = _bounds(hull, n, max(float(k_max_factor), float(np.max(k)) * 1.01))
    opt = nlopt.opt(alg, 4 * n)
    opt.set_maxeval(int(maxeval))
    fg = _objective(hull.points, str(loss))
    x0 = _pack(k, c)
    v0 = float(fg(jnp.asarray(x0, jnp.float32))[0])
    x, _, _ = _run(opt, fg, x0, lo, hi)
    v1 = float(fg(jnp.asarray(x, jnp.float32))[0])
    # keep the polish only when it helped (L-BFGS can stop on round-off at a worse point)
    return _unpack(np.asarray(x)) if v1 < v0 else (np.asarray(k), np.asarray(c))
