"""The fit's small loops on one grain, and where a grain fitted alone spends its time.

    PYTHONPATH=src python experiments/bench/small_loops.py              # 300 gradient / polish steps
    taskset -c 0 env PYTHONPATH=src python experiments/bench/small_loops.py   # the same on one core
    PYTHONPATH=src python experiments/bench/small_loops.py --phases     # per phase of the alone fits

Without --phases: median seconds of `descend` (300 gradient steps, radial loss, Adam) and of
`occupancy_polish` (300 steps, the default's batch of 4,000 from a pool of 32,000) for one grain of
2,000 points on a unit sphere and 40 control points, compile excluded. With --phases: the bench's
alone fits (`mbgen.bench.fit_seconds_alone`, 10 Ottawa-like grains) with each phase of
`mbgen.serialize.fit` wrapped by a timer that waits for its JAX result (the wrappers' waits add a
little to the total).
"""

import argparse
import collections
import inspect
import time

import jax
import jax.numpy as jnp
import numpy as np


def loops():
    from mbgen.serialize.fit import serializer_config
    from mbgen.serialize.gradient import GSParams, descend
    from mbgen.serialize.occupancy import occupancy_params, occupancy_polish

    p = GSParams(steps=300, lr=0.003, optimizer="adam", loss="radial", reduction="mean", rounds=3, schedule="cosine")
    rng = np.random.default_rng(0)
    G, m, n = 1, 2000, 40
    H = jnp.asarray(rng.normal(size=(G, m, 3)), jnp.float32)
    H = H / jnp.linalg.norm(H, axis=-1, keepdims=True)
    w = jnp.ones((G, m), jnp.float32)
    c = jnp.asarray(rng.normal(size=(G, n, 3)) * 0.4, jnp.float32)
    k = jnp.full((G, n), 0.02, jnp.float32)
    occ = occupancy_params(serializer_config("default").occupancy)
    Q = jnp.asarray(rng.normal(size=(G, 32000, 3)), jnp.float32)
    Y = jnp.sign(1 - jnp.linalg.norm(Q, axis=-1))
    keys = jax.random.split(jax.random.PRNGKey(0), G)

    def median(fn, reps=7):
        jax.block_until_ready(fn())
        ts = []
        for _ in range(reps):
            t = time.perf_counter()
            jax.block_until_ready(fn())
            ts.append(time.perf_counter() - t)
        return float(np.median(ts))

    print(f"descend, 300 steps: {median(lambda: descend(k, c, H, w, p)):.4f} s")
    print(f"occupancy_polish, 300 steps: {median(lambda: occupancy_polish(k, c, Q, Y, H, w, keys, occ)):.4f} s")


def phases():
    import mbgen.serialize.fit as F
    from mbgen.bench import fit_seconds_alone

    T = collections.defaultdict(float)

    def timed(name, fn):
        def run(*a, **k):
            t = time.perf_counter()
            r = fn(*a, **k)
            jax.block_until_ready(r)
            T[name] += time.perf_counter() - t
            return r
        return run

    for name in ("interior_seed", "init_population", "gradient_search", "_occupancy_pools",
                 "occupancy_polish", "hull_from_config"):
        if hasattr(F, name):
            setattr(F, name, timed(name, getattr(F, name)))
    for name, cls in vars(F).items():
        if inspect.isclass(cls) and issubclass(cls, F.GlobalOptimizer) and cls is not F.GlobalOptimizer:
            search = cls.search

            def s(self, *a, _search=search, _name=name, **k):
                t = time.perf_counter()
                r = _search(self, *a, **k)
                jax.block_until_ready(r[:2])
                T[f"global stage ({_name})"] += time.perf_counter() - t
                return r
            cls.search = s
    cfgs = {"default": (F.serializer_config("default"), {"overlap": False})}
    fit_seconds_alone(cfgs, 10, 0)  # warm-up (compiles)
    T.clear()
    sec = fit_seconds_alone(cfgs, 10, 0)["default"]
    print(f"alone, labels in turn: median {np.median(sec):.3f} s/grain, mean {np.mean(sec):.3f}")
    for name, v in sorted(T.items(), key=lambda x: -x[1]):
        print(f"  {name:32s} {v / 10:.3f} s/grain")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phases", action="store_true")
    phases() if ap.parse_args().phases else loops()
