"""The default run's host-side costs cut on 2026-12-24, each timed beside its old way in one process.

    PYTHONPATH=src python experiments/bench/host_overheads.py [--reps 2] [--grains 24]

Rows (each "before" and "after" alternate `reps` times; medians):
- train curves: the train stage's four 20,000-step curves logged to a fresh SQLite MLflow store
  point by point (before) or thinned to <= 1,000 points (`mbgen.tracking.curve_points`, after);
- synthetic knobs: `mbgen.synth.population_params` for the default data, composing
  conf/data/synth/ottawa.yaml (before, what the segment stage paid) or not, since the stage
  passes every knob (after);
- polish batch draws: one grain's 300 occupancy-polish batches of 4,000 pool indices drawn inside
  the step loop (before) or in one vectorised call before it (`occupancy_polish`, after; the same
  indices, checked);
- serialize batches: the default data's grains (Ottawa-like, `mbgen.synth`) fitted in batches of
  8 by `fit_grains` one batch after another with the polish's labels made after the gradient
  search (before), or by `fit_batches` with the labels beside the fit (after); the avatars and fit
  reports are checked equal.
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def _curves(fresh: Path, thinned: bool) -> float:
    from mlflow import MlflowClient

    from mbgen.tracking import Tracker

    client = MlflowClient(f"sqlite:///{fresh / 'mlflow.db'}")
    exp = client.create_experiment("curves")
    tr = Tracker(client, client.create_run(exp).info.run_id, exp)
    steps = np.arange(20_000)
    t = time.perf_counter()
    for key in ("recon", "kl", "beta", "loss"):
        tr.log_curve(f"train/{key}", np.random.default_rng(0).random(20_000), steps, max_points=1000 if thinned else None)
    return time.perf_counter() - t


def _knobs(compose: bool) -> float:
    import dataclasses

    from mbgen.config import SynthConfig, _group_node
    from mbgen.synth.grains import population_params

    knobs = dataclasses.asdict(SynthConfig())
    _group_node.cache_clear()
    t = time.perf_counter()
    if compose:
        population_params("ottawa")  # composes the file, as the stage's call did before
    else:
        population_params("ottawa", **knobs)
    return time.perf_counter() - t


def _polish_draws(reps: int) -> dict:
    import jax
    import jax.numpy as jnp

    keys = jax.random.split(jax.random.PRNGKey(0), 300)
    draw = lambda k: jax.random.randint(k, (4000,), 0, 32000)  # noqa: E731
    inside = jax.jit(lambda ks: jax.lax.scan(lambda c, k: (c, draw(k)), 0, ks)[1])
    before = jax.jit(jax.vmap(draw))
    assert bool(jnp.all(inside(keys) == before(keys))), "the two ways drew different indices"
    # only the draws' cost: the scanned version also carries a sum so the loop cannot be hoisted
    loop = jax.jit(lambda ks: jax.lax.scan(lambda c, k: (c + jnp.sum(draw(k)), None), 0, ks)[0])
    vec = jax.jit(lambda ks: jnp.sum(jax.vmap(draw)(ks)))
    out = {}
    for _ in range(reps):
        for after, fn in ((False, loop), (True, vec)):
            jax.block_until_ready(fn(keys))
            ts = []
            for _ in range(7):
                t = time.perf_counter()
                jax.block_until_ready(fn(keys))
                ts.append(time.perf_counter() - t)
            out.setdefault(("polish batch draws", after), []).append(float(np.median(ts)))
    return out


def _serialize(grains, cfg, piped: bool):
    import mbgen.serialize.fit as F

    batches = [grains[i:i + 8] for i in range(0, len(grains), 8)]
    t = time.perf_counter()
    if piped:
        out = [r for b in F.fit_batches(batches, cfg, seed=0, pad_to=8) for r in b]
    else:
        fit_hulls = F.fit_hulls
        F.fit_hulls = lambda *a, **k: fit_hulls(*a, **k, overlap=False)
        try:
            out = [r for b in batches for r in F.fit_grains(b, cfg, seed=0, pad_to=8)]
        finally:
            F.fit_hulls = fit_hulls
    return time.perf_counter() - t, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--grains", type=int, default=24)
    args = ap.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.reps):
            for thinned in (False, True):
                d = Path(tmp) / f"{r}_{thinned}"
                d.mkdir()
                rows.setdefault(("train curves", thinned), []).append(_curves(d, thinned))
    for _ in range(args.reps):
        for after in (False, True):
            rows.setdefault(("synthetic knobs", after), []).append(_knobs(compose=not after))

    rows.update(_polish_draws(args.reps))

    from mbgen.io.grains import Grain
    from mbgen.serialize.fit import fit_grains, serializer_config
    from mbgen.synth import make_grains

    cfg = serializer_config("default")
    grains = [Grain(name=f"ottawa_{i:05d}", points=m.vertices.copy(), normals=m.vertex_normals.copy(), mesh=m, units="um")
              for i, m in enumerate(make_grains("ottawa", args.grains, seed=0))]
    fit_grains(grains[:8], cfg, seed=0, pad_to=8)  # compile outside the timing
    same = True
    for _ in range(args.reps):
        outs = {}
        for after in (False, True):
            sec, outs[after] = _serialize(grains, cfg, after)
            rows.setdefault(("serialize batches", after), []).append(sec)
        for a, b in zip(outs[False], outs[True]):
            ma = {k: v for k, v in a["metrics"].items() if k != "seconds"}
            mb = {k: v for k, v in b["metrics"].items() if k != "seconds"}
            same &= bool(np.array_equal(a["k"], b["k"]) and np.array_equal(a["centers"], b["centers"])
                         and all(ma[k] == mb[k] or (np.isnan(ma[k]) and np.isnan(mb[k])) for k in ma))
    print("| cost | before s | after s | saved s |")
    print("|---|---|---|---|")
    for name in ("train curves", "synthetic knobs", "polish batch draws", "serialize batches"):
        b, a = np.median(rows[(name, False)]), np.median(rows[(name, True)])
        print(f"| {name} | {b:.3f} | {a:.3f} | {b - a:.3f} |")
    print(f"serialize: avatars and fit reports equal before/after: {same}; {args.grains} grains, {args.reps} reps")


if __name__ == "__main__":
    main()
