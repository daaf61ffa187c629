"""Benchmarks: each prints our figure beside a baseline measured in the same run.

Run one with ``python -m mbgen.bench NAME [count]``; ``python -m mbgen.bench`` lists them.
"""

from __future__ import annotations

import os
import resource
import sys
import time

import numpy as np

BENCHMARKS: dict = {}


def _register(fn):
    BENCHMARKS[fn.__name__.removeprefix("bench_")] = fn
    return fn


def _cpu() -> float:
    """CPU seconds of this process and its finished children (worker pools end before it is read)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


# ---------------------------------------------------------------------------------------------
# evaluate: shape features and metaball meshing (issue 5)
# ---------------------------------------------------------------------------------------------


def bench_avatars(count: int, n: int = 40, rng: np.random.Generator | int = 0):
    """Seeded grain-like avatars: n control points inside a random ellipsoid, one connected blob.

    Stand-ins for fitted avatars (same n and size spread) so the benchmark needs no earlier stage.
    """
    from mbgen.metaball import AvatarSet

    rng = np.random.default_rng(rng)
    axes = rng.uniform(0.5, 1.0, (count, 1, 3))
    c = rng.normal(size=(count, n, 3))
    c /= np.linalg.norm(c, axis=-1, keepdims=True)
    c *= rng.uniform(0.0, 1.0, (count, n, 1)) ** (1 / 3) * 0.8 * axes
    k = rng.uniform(0.005, 0.02, (count, n)) * (40 / n)  # the same total weight for any n: one blob
    return AvatarSet(k=k, centers=c, units="mm", source="mbgen.bench.bench_avatars")


@_register
def bench_features(count: int = 1000, resolution: int = 48, workers: int = 2, baseline_count: int = 50) -> dict:
    """Shape features of `count` avatars, meshing included: batched workers vs one at a time.

    The baseline (a plain loop of `shape_features` in this process) is timed on `baseline_count`
    avatars and scaled to `count`; the line says so.
    """
    from mbgen.features import shape_features, shape_features_many

    avatars = bench_avatars(count)
    c0, t0 = _cpu(), time.perf_counter()
    df = shape_features_many(avatars, resolution=resolution, workers=workers)
    ours, ours_cpu = time.perf_counter() - t0, _cpu() - c0
    nb = min(baseline_count, count)
    c0, t0 = _cpu(), time.perf_counter()
    for i in range(nb):
        shape_features(avatars[i], resolution=resolution)
    base, base_cpu = (time.perf_counter() - t0) / nb * count, (_cpu() - c0) / nb * count
    print(f"shape features of {count} avatars (n={avatars.n}, resolution {resolution}, meshing included)")
    print(f"  load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machines make wall time noisy)")
    print(f"  ours: shape_features_many, {workers} workers   wall {ours:7.1f} s   CPU {ours_cpu:7.1f} s (workers included)")
    print(f"  baseline: one at a time, 1 process  wall {base:7.1f} s   CPU {base_cpu:7.1f} s (timed on {nb}, x{count / nb:g})")
    print(f"  phi {df['phi'].mean():.3f} ± {df['phi'].std():.3f}, C {df['C'].mean():.3f} ± {df['C'].std():.3f}")
    return {"seconds": ours, "cpu_seconds": ours_cpu, "baseline_seconds": base, "baseline_cpu_seconds": base_cpu}


@_register
def bench_mesh_grid(count: int = 20, resolution: int = 48) -> dict:
    """Field grid of mesh_metaball: separable NumPy pass vs the jitted kernel on the flattened grid."""
    import jax.numpy as jnp

    from mbgen import metaball as mb

    avatars = bench_avatars(count)
    n = resolution + 5
    origin, h = np.full(3, -1.0), 2.0 / (n - 1)
    axes = [origin[i] + h * np.arange(n) for i in range(3)]
    grid = jnp.asarray(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3), jnp.float32)
    args = [(jnp.asarray(a.k, jnp.float32), jnp.asarray(a.centers, jnp.float32)) for a in avatars]
    mb._radius_field(*args[0], grid).block_until_ready()  # compile outside the clock
    t0 = time.perf_counter()
    for k, c in args:
        mb._radius_field(k, c, grid).block_until_ready()
    base = (time.perf_counter() - t0) / count
    t0 = time.perf_counter()
    for a in avatars:
        mb._grid_values(a.k, a.centers, origin, h, (n, n, n))
    ours = (time.perf_counter() - t0) / count
    print(f"metaball field on a {n}^3 grid, n={avatars.n} control points")
    print(f"  ours: separable NumPy        {1e3 * ours:7.1f} ms/grid")
    print(f"  baseline: jitted, flattened  {1e3 * base:7.1f} ms/grid")
    return {"seconds": ours, "baseline_seconds": base}


@_register
def bench_novelty(count: int = 200, parents: int = 290) -> dict:
    """Nearest-parent descriptor distances: float32 ranking + exact refine vs exact all pairs."""
    from mbgen.compare import descriptor_distances, nearest_descriptors

    p, c = bench_avatars(parents, rng=0), bench_avatars(count, rng=1)
    t0 = time.perf_counter()
    j, d = nearest_descriptors(c, p)
    ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    full = descriptor_distances(c, p)
    base = time.perf_counter() - t0
    same = float(np.mean(full.argmin(axis=1) == j))
    print(f"nearest parent (rotation-invariant Chamfer) of {count} avatars among {parents}, n={p.n}")
    print(f"  ours: float32 ranking + exact best 4   {1e3 * ours / count:7.1f} ms/avatar")
    print(f"  baseline: exact all pairs            {1e3 * base / count:7.1f} ms/avatar")
    print(f"  same nearest parent: {100 * same:.0f} %, largest distance difference {np.max(np.abs(d - full.min(axis=1))):.2e}")
    return {"seconds": ours, "baseline_seconds": base}


_BENCH_SETS: dict = {}


def _bench_stage(cfg, ctx) -> dict:
    """Stands in for serialize / generate: writes the benchmark's avatar set as that stage's file."""
    name, data = _BENCH_SETS[ctx.stage]
    data.save(ctx.stage_dir / name)
    return {}


@_register
def bench_evaluate(clones: int = 1000, parents: int = 100, workers: int = 2) -> dict:
    """The whole evaluate stage (clones + both baselines) on a synthetic run folder.

    Baseline: the same work done naively, i.e. features one particle at a time (timed on ≤ 50)
    and novelty by exact all pairs (timed on 20 queries), scaled to the stage's counts.
    """
    import tempfile
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from mbgen import pipeline
    from mbgen.compare import descriptor_distances
    from mbgen.features import shape_features

    conf = Path(__file__).resolve().parent / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose("config", overrides=["progress=false", f"evaluate.workers={workers}"])
    p, c = bench_avatars(parents, rng=0), bench_avatars(clones, rng=1)
    _BENCH_SETS.update(serialize=("avatars.npz", p), generate=("clones.npz", c))
    saved = {s: pipeline.STAGES[s] for s in _BENCH_SETS}
    try:
        # the earlier stages hand over through the real manifests, run by the pipeline
        for s in _BENCH_SETS:
            pipeline.STAGES[s] = (f"{__name__}:_bench_stage", ())
        with tempfile.TemporaryDirectory() as tmp:
            run = Path(tmp)
            for s in _BENCH_SETS:
                pipeline.run_stage(cfg, run, s)
            t0 = time.perf_counter()
            pipeline.run_stage(cfg, run, "evaluate")
            ours = time.perf_counter() - t0
    finally:
        pipeline.STAGES.update(saved)
    total = parents + 3 * clones  # parents, clones and two baselines of as many
    nb = min(50, clones)
    t0 = time.perf_counter()
    for i in range(nb):
        shape_features(c[i], resolution=int(cfg.evaluate.resolution))
    feats = (time.perf_counter() - t0) / nb * total
    t0 = time.perf_counter()
    descriptor_distances(bench_avatars(20, rng=2), p)
    nov = (time.perf_counter() - t0) / 20 * 3 * clones
    print(f"evaluate stage: {parents} parents, {clones} clones, 2 baselines of {clones}, {workers} workers")
    print(f"  load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"  ours: the stage                         {ours:7.1f} s")
    print(f"  baseline: one at a time + exact pairs   {feats + nov:7.1f} s (features {feats:.0f} s, novelty {nov:.0f} s; scaled from samples)")
    return {"seconds": ours, "baseline_seconds": feats + nov}


# ---------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in BENCHMARKS:
        print("benchmarks:", ", ".join(sorted(BENCHMARKS)))
        return
    BENCHMARKS[argv[0]](*(int(x) for x in argv[1:]))


if __name__ == "__main__":
    main()
