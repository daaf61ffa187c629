"""The gradient search's 300 Adam steps (`mbgen.serialize.gradient.descend`'s step: radial loss, written-out
gradient) at several scan unrolls, alternating in one process, on random points and control points.

    PYTHONPATH=src python experiments/serialize_ga_vs_nlopt/unroll_ab.py G M UNROLL [UNROLL ...] [--reps 8]

G grains of M points each and 40 control points; prints the median and minimum ms of the 300 steps
per unroll (`mbgen.serialize.kernel.scan_unroll` picks the unroll the fit uses) and checks that every
unroll gives the same bits.
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbgen.serialize import kernel as K


def descend_with(unroll: int, steps: int = 300):
    opt = optax.adam(optax.cosine_decay_schedule(3e-3, steps))

    def plg(k, c, H, w):
        f = K.field_at(k, c, H, unroll=unroll)
        ell, pull = jax.vjp(lambda ff: K.point_loss(ff, "radial"), f)
        (a,) = pull(w)
        return jnp.sum(w * ell, axis=-1), K.field_pullback(k, c, H, a, unroll=unroll)

    @jax.jit
    def descend(k, c, H, w):
        def step(state, _):
            params, ost = state
            per, g = plg(params[0], params[1], H, w)
            upd, ost = opt.update(g, ost, params)
            return (optax.apply_updates(params, upd), ost), per

        (params, _), hist = jax.lax.scan(step, ((k, c), opt.init((k, c))), None, length=steps)
        return params[0], params[1], hist

    return descend


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("G", type=int)
    ap.add_argument("M", type=int)
    ap.add_argument("unrolls", type=int, nargs="+")
    ap.add_argument("--reps", type=int, default=8)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    G, m, n = args.G, args.M, 40
    H = rng.normal(size=(G, m, 3)).astype(np.float32)
    H /= np.linalg.norm(H, axis=-1, keepdims=True)
    c = (0.5 * rng.normal(size=(G, n, 3))).astype(np.float32)
    k = np.full((G, n), 0.02, np.float32)
    w = np.full((G, m), 1.0 / m, np.float32)
    fns = {u: descend_with(u) for u in args.unrolls}
    outs = {u: [np.asarray(x) for x in jax.block_until_ready(f(k, c, H, w))] for u, f in fns.items()}
    ref = outs[args.unrolls[0]]
    same = all(np.array_equal(a, b) for o in outs.values() for a, b in zip(o, ref))
    ts = {u: [] for u in args.unrolls}
    for _ in range(args.reps):
        for u, f in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(f(k, c, H, w))
            ts[u].append(time.perf_counter() - t)
    print(f"G={G} m={m} n={n}, the fit's unroll {K.scan_unroll(jnp.zeros((G, n)), jnp.zeros((G, m, 3)))}, "
          f"all unrolls bit-identical: {same}")
    for u in args.unrolls:
        print(f"  unroll {u:3d}: 300 steps median {1e3 * np.median(ts[u]):.1f} ms, min {1e3 * np.min(ts[u]):.1f}")


if __name__ == "__main__":
    main()
