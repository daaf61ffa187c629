"""Benchmarks: each prints our figure beside a baseline measured in the same run (never timed tests).

Run one with ``python -m mbgen.bench NAME [key=value ...]`` (a value with commas is a tuple, e.g.
``python -m mbgen.bench segment sizes=256,512``); ``python -m mbgen.bench`` lists them.
Each area keeps its benchmark in its own block below; BENCHMARKS at the end names them all.
"""

from __future__ import annotations

import dataclasses
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CONF = Path(__file__).parent / "conf"


# ---------------------------------------------------------------------------------------------
# segment: seconds and peak memory of segment_volume (its defaults: whole grains) on uint16 volumes
# of n³ voxels, beside the previous pipeline (peak_local_max markers, no merge, no pore filling,
# no fragment check) and Otsu + connected-component labelling (the least a segmenter does), on the
# same volume. Each size and method runs in a fresh process so that its peak memory is its own.
# ---------------------------------------------------------------------------------------------

_SEGMENT_CHILD = r"""
import json, resource, sys, time
import numpy as np
from scipy import ndimage
from skimage.filters import threshold_otsu
from mbgen.synth.volume import make_volume
from mbgen.segment import segment_volume
n, which = int(sys.argv[1]), sys.argv[2]
tile, _, _ = make_volume("ottawa", 120, seed=0, shape=[128, 128, 128], voxel_size=16.0, margin=0)
reps = -(-n // 128)
vol = np.ascontiguousarray(np.tile(tile, (reps, reps, reps))[:n, :n, :n])
del tile
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
if which == "label":
    lab, count = ndimage.label(vol > threshold_otsu(vol))
elif which == "previous":
    res = segment_volume(vol, voxel_size=16.0, denoise="gaussian", markers="peak_local_max", min_distance=140.0,
                         merge=False, fill_pores=False, drop_fragments=False, border_ratio=1.0, split_level=0.0,
                         join_pieces=False)
    count = res.report["grains"]
else:
    res = segment_volume(vol, voxel_size=16.0, denoise="gaussian")
    count = res.report["grains"]
sec = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
print(json.dumps({"n": n, "which": which, "seconds": sec, "peak_gib": peak / 2**20, "input_peak_gib": base / 2**20, "grains": int(count)}))
"""


def bench_segment(*, sizes=(256, 512)) -> list[dict]:
    """Segment seconds and peak resident memory (GiB) for n³ uint16 volumes, ours vs the previous pipeline."""
    rows = []
    for n in (sizes,) if isinstance(sizes, int) else sizes:
        for which in ("label", "previous", "ours"):
            out = subprocess.run([sys.executable, "-c", _SEGMENT_CHILD, str(n), which], capture_output=True, text=True, check=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            r = rows[-1]
            print(f"{n}³ {which:8s}: {r['seconds']:7.1f} s, peak {r['peak_gib']:.2f} GiB "
                  f"(before the step {r['input_peak_gib']:.2f} GiB), {r['grains']} grains", flush=True)
    return rows



# ----------------------------------------------------------------------------------------------
# prior check (mbgen.prior)
# ----------------------------------------------------------------------------------------------
def bench_prior(*, dims: int = 128, grains: int = 290, loop_dims: int = 4, seed: int = 0) -> dict:
    """Seconds for the vectorised NUTS prior check vs a per-dimension loop and the closed form.

    NUTS settings (chains, warmup, samples, chain_method) are those of
    ``conf/prior_check/default.yaml``, so the figure is the stage's cost. Latents: σ_i uniform in
    [0.2, 0.5], μ_i ~ N(0, √(1 − σ_i²)) (aggregate N(0, 1)).

    Baselines, same run: one NUTS model per dimension in a Python loop, timed on `loop_dims`
    dimensions and scaled to `dims` (printed as an extrapolation); the closed-form moment estimate
    (no intervals, no diagnostics), with the largest gap between it and the posterior means.
    """
    from mbgen.prior import check_prior, moment_estimate

    pc = _compose().prior_check
    nuts = dict(chains=int(pc.chains), warmup=int(pc.warmup), samples=int(pc.samples),
                chain_method=str(pc.chain_method), likelihood=str(pc.likelihood))
    rng = np.random.default_rng(seed)
    sigma = rng.uniform(0.2, 0.5, (grains, dims))
    mu = rng.normal(0.0, np.sqrt(1.0 - sigma**2))

    # CPU seconds beside wall seconds: on a shared machine the wall figure depends on the load
    t0, c0 = time.perf_counter(), time.process_time()
    ours = check_prior(mu, sigma, seed=seed, **nuts)
    t_ours, c_ours = time.perf_counter() - t0, time.process_time() - c0

    t0 = time.perf_counter()
    m_loc, m_scale = moment_estimate(mu, sigma)
    t_moment = time.perf_counter() - t0

    t0, c0 = time.perf_counter(), time.process_time()
    for d in range(min(loop_dims, dims)):
        check_prior(mu[:, [d]], sigma[:, [d]], seed=seed, **nuts)
    scale = dims / min(loop_dims, dims)
    t_loop, c_loop = (time.perf_counter() - t0) * scale, (time.process_time() - c0) * scale

    gap = max(np.abs(ours.table["loc_mean"] - m_loc).max(), np.abs(ours.table["scale_mean"] - m_scale).max())
    print(f"prior check, {dims} dims x {grains} grains, NUTS {nuts['chains']} chains x "
          f"({nuts['warmup']} warmup + {nuts['samples']} draws), {nuts['chain_method']}")
    print(f"  vectorised over dims (ours)      {t_ours:8.2f} s wall {c_ours:8.2f} s CPU   verdict {ours.verdict!r}, "
          f"R-hat max {ours.counts['rhat_max']:.4f}, ESS min {ours.counts['ess_min']:.0f}")
    print(f"  per-dimension loop (baseline)    {t_loop:8.2f} s wall {c_loop:8.2f} s CPU   (timed on {min(loop_dims, dims)} dims, scaled to {dims})")
    print(f"  closed-form moments (baseline)   {t_moment:8.4f} s wall                 max |posterior mean - moment| = {gap:.4f}")
    print(f"  load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return {"seconds": t_ours, "cpu_seconds": c_ours, "loop_seconds": t_loop, "loop_cpu_seconds": c_loop, "moment_seconds": t_moment, "max_gap": float(gap)}



def _timeit(fn, repeat: int) -> float:
    """Best-of-`repeat` seconds of fn() (fn must block until its result is ready)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _compose(overrides: list[str] | None = None):
    """The app's typed config (conf/config.yaml and its defaults) with `overrides`, as `mbgen` resolves it."""
    from mbgen.config import compose, validate

    return validate(compose(list(overrides or [])))


# --- VAE training and generation ---------------------------------------------------------------


def bench_vae(*, settings: str = "default", n_parents: int = 24, chunk: int = 200, plain_steps: int = 100, repeat: int = 3,
              clones: int = 1000) -> dict:
    """Training steps per second at the paper's sizes (batch 64) and decoding 1,000 clones.

    `settings`: "default" trains as the train stage does by default (conf/train/default.yaml:
    unit-reach shapes, matched slots, the aspect-conditioned decoder); "paper" as the paper
    (`TrainConfig.paper()`: 9 rotations, shuffling, physical sizes, unconditional). Model sizes are
    conf/model/vae.yaml's (160-1024-512-256-128, latent 128) either way. Three ways to run the same
    step: the textbook ``nnx.jit`` step with ``nnx.Optimizer`` and a host-drawn batch (the
    baseline), our pure jitted step called once per step, and `chunk` steps folded into one
    compiled call with ``lax.scan`` (what `mbgen.vae.train.fit` runs).
    """
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax
    from flax import nnx

    from mbgen.generate import check_solids, decode_latents, sample_factors, sample_latents
    from mbgen.vae.models import VAE
    from mbgen.vae.train import TrainConfig, build_trainer, vae_loss

    if settings not in ("default", "paper"):
        raise ValueError(f"bench vae: settings must be 'default' or 'paper', got '{settings}'")
    cfg = _compose()
    vcfg = cfg.model
    tcfg = cfg.train if settings == "default" else TrainConfig.paper(batch_size=64)
    tcfg = dataclasses.replace(tcfg, steps=20_000, scan_steps=chunk)
    rng = np.random.default_rng(0)
    desc = vae_parents(n_parents, vcfg.n_control, rng)
    trainer = build_trainer(desc, vcfg, tcfg)
    vcfg, st = trainer.vcfg, trainer.standardizer
    out = {"settings": settings, "size": tcfg.size, "slots": tcfg.slots, "condition_dim": vcfg.condition,
           "rotations": tcfg.augment.rotations, "shuffle": int(tcfg.augment.shuffle), "stretches": tcfg.augment.stretches}

    # baseline: nnx.jit + nnx.Optimizer, a batch drawn on the host each step
    model = VAE(vcfg, rngs=nnx.Rngs(0))
    opt = nnx.Optimizer(model, optax.adam(tcfg.learning_rate), wrt=nnx.Param)
    data = np.asarray(trainer.data)
    flat = st.transform(data.reshape(len(data), -1)).astype(np.float32)
    cond = np.asarray(trainer.cond)

    @nnx.jit
    def nnx_step(model, opt, batch, c, key, beta):
        def loss_fn(m):
            x_hat, mu, logvar = m(batch, key, c)
            return vae_loss(batch, x_hat, mu, logvar, beta, tcfg.recon_weight)[0]

        loss, grads = nnx.value_and_grad(loss_fn)(model)
        opt.update(model, grads)
        return loss

    def run_nnx():
        loss = None
        for i in range(plain_steps):
            idx = rng.integers(0, len(flat), tcfg.batch_size)
            loss = nnx_step(model, opt, jnp.asarray(flat[idx]), jnp.asarray(cond[idx]), jax.random.key(i), 1.0)
        jax.block_until_ready(loss)

    run_nnx()
    out["nnx_jit_ms_per_step"] = 1e3 * _timeit(run_nnx, repeat) / plain_steps

    state = trainer.init_state()

    def run_plain():
        nonlocal state
        for _ in range(plain_steps):
            state, m = trainer.plain_step(state)
        jax.block_until_ready(m["loss"])

    run_plain()
    out["plain_step_ms_per_step"] = 1e3 * _timeit(run_plain, repeat) / plain_steps

    def run_scan():
        nonlocal state
        state, m = trainer.run_chunk(state, chunk)
        jax.block_until_ready(m["loss"])

    t0 = time.perf_counter()
    run_scan()
    out["scan_compile_s"] = time.perf_counter() - t0
    out["scan_ms_per_step"] = 1e3 * _timeit(run_scan, repeat) / chunk
    out["scan_20k_steps_s"] = 20_000 * out["scan_ms_per_step"] / 1e3
    out["encode_once"] = int(trainer.encode_rows is not None)
    if trainer.encode_rows is not None:
        # the same scanned step encoding every batch row (the step before encode-once), same run
        every = build_trainer(desc, cfg.model, tcfg, encode_once=False)
        state_every = every.init_state()

        def run_every():
            nonlocal state_every
            state_every, m = every.run_chunk(state_every, chunk)
            jax.block_until_ready(m["loss"])

        run_every()
        out["scan_every_row_ms_per_step"] = 1e3 * _timeit(run_every, repeat) / chunk
    out["nnx_jit_20k_steps_s"] = 20_000 * out["nnx_jit_ms_per_step"] / 1e3

    m = trainer.model(state)
    # z ~ N(0, I), size and aspects from the parents' fitted normals (the paper's draw); the generate
    # stage's default since d092d8b draws around the parents' posteriors instead, at the same decode cost
    z = sample_latents(jax.random.key(3), clones, vcfg.latent)
    reach, c = sample_factors(st, jax.random.key(4), clones)
    decode_latents(m, st, z, reach, c)
    out["decode_1000_s"] = _timeit(lambda: decode_latents(m, st, z, reach, c), repeat) * 1000 / clones
    d = decode_latents(m, st, z, reach, c)
    check_solids(d[:16])
    out["check_1000_s"] = _timeit(lambda: check_solids(d), 1) * 1000 / clones
    return out


def _cpu() -> float:
    """CPU seconds of this process and its finished children (worker pools end before it is read)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


# ---------------------------------------------------------------------------------------------
# evaluate: shape features and metaball meshing
# ---------------------------------------------------------------------------------------------


def vae_parents(count: int, n: int, rng: np.random.Generator | int = 0) -> np.ndarray:
    """Seeded random training descriptors (count, n, 4) for the VAE benchmarks: weights k in
    [0.01, 0.05], centres N(0, 0.15²). The step's cost depends on their number, not their shapes."""
    rng = np.random.default_rng(rng) if isinstance(rng, (int, np.integer)) else rng
    return np.concatenate([rng.uniform(0.01, 0.05, (count, n, 1)), rng.normal(0, 0.15, (count, n, 3))], -1)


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


def bench_select(count: int = 5000, workers: int = 2, baseline_count: int = 1000) -> dict:
    """The meshing of generate.select=matched's pool (`mbgen.generate.selection_descriptors`, the
    default pool of 5 x 1,000 clones): `workers` processes vs this process alone, on the same avatars.

    The baseline (workers=1, the stage before 2026-12-25) is timed on the first `baseline_count` and
    scaled to `count`; the line says so. The workers' start-up is in our figure.
    """
    from mbgen.generate import selection_descriptors

    avatars = bench_avatars(count)
    desc = np.concatenate([avatars.k[..., None], avatars.centers], axis=-1)
    selection_descriptors(desc[:2])  # numba's kernels loaded (or compiled) before either is timed
    c0, t0 = _cpu(), time.perf_counter()
    ours_s = selection_descriptors(desc, workers=workers)
    ours, ours_cpu = time.perf_counter() - t0, _cpu() - c0
    nb = min(baseline_count, count)
    c0, t0 = _cpu(), time.perf_counter()
    base_s = selection_descriptors(desc[:nb], workers=1)
    base, base_cpu = (time.perf_counter() - t0) / nb * count, (_cpu() - c0) / nb * count
    same = bool(np.array_equal(ours_s[:nb], base_s, equal_nan=True))
    print(f"selection descriptors of a pool of {count} avatars (n={avatars.n}, mesh resolution 48)")
    print(f"  load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machines make wall time noisy)")
    print(f"  ours: {workers} processes              wall {ours:7.1f} s   CPU {ours_cpu:7.1f} s (workers included)")
    print(f"  baseline: 1 process                wall {base:7.1f} s   CPU {base_cpu:7.1f} s (timed on {nb}, x{count / nb:g})")
    print(f"  the same descriptors on the {nb} both measured: {same}")
    return {"seconds": ours, "cpu_seconds": ours_cpu, "baseline_seconds": base, "baseline_cpu_seconds": base_cpu,
            "same": same}


def _separable_numpy(k, centers, origin, spacing, shape) -> np.ndarray:
    """The NumPy loop `radius_field_on_grid` replaced (four passes over the grid per control
    point), kept as the bench's baseline."""
    dtype = np.float32
    axes = [origin[i] + spacing * np.arange(shape[i]) for i in range(3)]
    d2 = [((axes[i][None, :] - np.asarray(centers)[:, i : i + 1]) ** 2).astype(dtype) for i in range(3)]
    f = np.zeros(shape, dtype=dtype)
    r2 = np.empty(shape, dtype=dtype)
    for i in range(len(k)):
        np.add(d2[0][i][:, None, None], d2[1][i][None, :, None], out=r2)
        r2 += d2[2][i][None, None, :]
        np.maximum(r2, np.finfo(dtype).tiny, out=r2)
        np.divide(dtype(k[i]), r2, out=r2)
        f += r2
    return 1.0 / np.sqrt(f)


def bench_mesh_grid(count: int = 20, resolution: int = 48) -> dict:
    """Field grid of mesh_metaball: the compiled separable loop (ours) vs the separable NumPy loop
    and the jitted kernel on the flattened grid, each compiled outside the clock."""
    import jax.numpy as jnp

    from mbgen import metaball as mb
    from mbgen.grid import radius_field_on_grid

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
    flat = (time.perf_counter() - t0) / count

    def per_grid(fn) -> float:
        fn(avatars.k[0], avatars.centers[0], origin, h, (n, n, n))  # compile outside the clock
        t0 = time.perf_counter()
        for a in avatars:
            fn(a.k, a.centers, origin, h, (n, n, n))
        return (time.perf_counter() - t0) / count

    ours, loop = per_grid(radius_field_on_grid), per_grid(_separable_numpy)
    print(f"metaball field on a {n}^3 grid, n={avatars.n} control points")
    print(f"  ours: compiled separable loop {1e3 * ours:7.1f} ms/grid")
    print(f"  baseline: separable NumPy     {1e3 * loop:7.1f} ms/grid")
    print(f"  baseline: jitted, flattened   {1e3 * flat:7.1f} ms/grid")
    return {"seconds": ours, "baseline_seconds": loop, "flattened_seconds": flat}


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


def bench_evaluate(clones: int = 1000, parents: int = 100, workers: int = 2) -> dict:
    """The whole evaluate stage (clones + both baselines) on a synthetic run folder.

    Baseline: the same work done naively, i.e. features one particle at a time (timed on ≤ 50)
    and novelty by exact all pairs (timed on 20 queries), scaled to the stage's counts.
    """
    import tempfile
    from pathlib import Path

    from mbgen import pipeline
    from mbgen.compare import descriptor_distances
    from mbgen.features import shape_features

    cfg = _compose(["progress=false", f"evaluate.workers={workers}"])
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
    # parents, clones and the two baselines of evaluate.baselines.count valid avatars each (null: as many as clones)
    per_baseline = clones if cfg.evaluate.baselines.count is None else min(int(cfg.evaluate.baselines.count), clones)
    total = parents + clones + 2 * per_baseline
    nb = min(50, clones)
    t0 = time.perf_counter()
    for i in range(nb):
        shape_features(c[i], resolution=int(cfg.evaluate.resolution))
    feats = (time.perf_counter() - t0) / nb * total
    t0 = time.perf_counter()
    descriptor_distances(bench_avatars(20, rng=2), p)
    nov = (time.perf_counter() - t0) / 20 * (clones + 2 * per_baseline)
    print(f"evaluate stage: {parents} parents, {clones} clones, 2 baselines of {per_baseline}, {workers} workers")
    print(f"  load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"  ours: the stage                         {ours:7.1f} s")
    print(f"  baseline: one at a time + exact pairs   {feats + nov:7.1f} s (features {feats:.0f} s, novelty {nov:.0f} s; scaled from samples)")
    return {"seconds": ours, "baseline_seconds": feats + nov}


# ---------------------------------------------------------------- serialize ----------------------


def _best_of(fn, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_serialize_kernel(G: int = 8, P: int = 32, m: int = 2000, n: int = 40, seed: int = 0) -> dict:
    """Pair evaluations per second of the GA fitness: JAX batched kernel vs a NumPy loop per individual.

    Both compute F(M) = Σ_j (f(H_j) − 1)² (paper Eq. 10) for P individuals; NumPy runs one grain
    (float64 broadcast per individual), JAX runs G grains at once (float32, jitted, chunked). The
    compile is excluded (done once per shape and reused for every generation).
    """
    import jax.numpy as jnp

    from mbgen.serialize.kernel import numpy_fitness, population_fitness

    rng = np.random.default_rng(seed)
    H = rng.normal(size=(G, m, 3))
    k = rng.uniform(0, 0.1, (G, P, n))
    c = rng.normal(size=(G, P, n, 3)) * 0.3
    w = np.ones((G, m))
    t_np = _best_of(lambda: numpy_fitness(k[0], c[0], H[0]), 2)
    args = [jnp.asarray(a, jnp.float32) for a in (k, c, H, w)]
    population_fitness(*args).block_until_ready()
    t_jx = _best_of(lambda: population_fitness(*args).block_until_ready())
    ours, base = G * P * m * n / t_jx, P * m * n / t_np
    F0 = numpy_fitness(k[0], c[0], H[0])
    err = float(np.max(np.abs(np.asarray(population_fitness(*args))[0] - F0) / F0))
    return {"numpy_pairs_per_s": base, "jax_pairs_per_s": ours, "speedup": ours / base, "max_rel_err": err}


def _division_loop(chunk: int = 8, op: str = "divide"):
    """The GA kernel's loop with each pair's work cut to one division and one add.

    `population_fitness` spends per (point, control point) pair 3 subtractions, 3 multiply-adds,
    a max, one division and one add; a float32 division is the one operation whose throughput
    the CPU caps well below its other arithmetic (one vector every several cycles), so a loop of
    the same shapes, padding, chunks and scan (its unroll chosen by `scan_unroll` as the kernel's)
    that does only f += k_i / (h_j + s_i) is what the kernel could reach if it were bound by its
    divisions alone. Measured rather than taken from a vendor table: the lanes, clock and divider
    of the machine the bench runs on are not known. ``op="multiply"`` is the control: the same
    loop with k_i * (h_j + s_i), which shows how much of the loop's time the divisions are.
    """
    import jax
    import jax.numpy as jnp

    from mbgen.serialize.kernel import population_chunks, scan_unroll

    if op not in ("divide", "multiply"):
        raise ValueError(f"_division_loop: op must be 'divide' or 'multiply', got '{op}'")

    @jax.jit
    def run(k, s, h):  # k, s (G, P, n); h (G, m) -> (ceil(P / chunk), G, chunk)
        G = k.shape[0]
        # chunked and padded as population_fitness does it (a padded s of 1: no division by zero)
        kc, sc = population_chunks(k, chunk), population_chunks(s, chunk, fill=1.0)
        # the kernel's field_at sees k (G, chunk, n) and points (G, 1, m, 3)
        unroll = scan_unroll(kc[0], jax.ShapeDtypeStruct((G, 1, h.shape[-1], 3), h.dtype))

        def one(ks):
            def body(f, kss):
                ki, si = kss
                d = h[:, None, :] + si[..., None]
                return f + (ki[..., None] / d if op == "divide" else ki[..., None] * d), None

            f0 = jnp.zeros((G, chunk, h.shape[-1]), k.dtype)
            f, _ = jax.lax.scan(body, f0, (jnp.moveaxis(ks[0], -1, 0), jnp.moveaxis(ks[1], -1, 0)), unroll=unroll)
            return jnp.sum(f, axis=-1)

        return jax.lax.map(one, (kc, sc))

    return run


def bench_division_bound(G: int = 8, P: int = 32, m: int = 2000, n: int = 40, seed: int = 0, rounds: int = 3) -> dict:
    """The GA kernel's pairs/s beside the division-bound loop's (`_division_loop`) and its
    multiply control, same shapes, the three timed in turn `rounds` times (best of each) so that
    all see the same state of the machine."""
    import jax.numpy as jnp

    from mbgen.serialize.kernel import population_fitness

    rng = np.random.default_rng(seed)
    H = jnp.asarray(rng.normal(size=(G, m, 3)), jnp.float32)
    k = jnp.asarray(rng.uniform(0, 0.1, (G, P, n)), jnp.float32)
    c = jnp.asarray(rng.normal(size=(G, P, n, 3)) * 0.3, jnp.float32)
    w = jnp.ones((G, m), jnp.float32)
    s = jnp.asarray(rng.uniform(1, 2, (G, P, n)), jnp.float32)
    h = jnp.asarray(rng.uniform(0, 1, (G, m)), jnp.float32)
    div, mul = _division_loop(), _division_loop(op="multiply")
    calls = {"kernel": lambda: population_fitness(k, c, H, w).block_until_ready(),
             "divide": lambda: div(k, s, h).block_until_ready(),
             "multiply": lambda: mul(k, s, h).block_until_ready()}
    for fn in calls.values():
        fn()
    best = dict.fromkeys(calls, np.inf)
    for _ in range(rounds):
        for name, fn in calls.items():
            best[name] = min(best[name], _best_of(fn))
    pairs = G * P * m * n
    return {"kernel_pairs_per_s": pairs / best["kernel"], "division_bound_pairs_per_s": pairs / best["divide"],
            "multiply_control_pairs_per_s": pairs / best["multiply"], "of_bound": best["divide"] / best["kernel"]}


def bench_serialize_scaling() -> list[dict]:
    """How the kernel's time grows with m, n and the number of grains (one axis at a time)."""
    rows = []
    for G, m, n in [(8, 500, 40), (8, 1000, 40), (8, 2000, 40), (8, 2000, 20), (8, 2000, 80), (1, 2000, 40),
                    (4, 2000, 40), (16, 2000, 40)]:
        r = bench_serialize_kernel(G=G, P=32, m=m, n=n)
        rows.append({"G": G, "m": m, "n": n, **r})
    return rows


def bench_serialize_grain(names=("2", "3", "9", "10"), batch: int = 4) -> dict:
    """Seconds per grain of the default serializer on real stones (one batched call, compile excluded)."""
    import os
    from pathlib import Path

    from mbgen.io.grains import load_grains
    from mbgen.serialize.fit import fit_hulls, hull_from_config, serializer_config

    data = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
    folder = data / "stones-eesd20"
    if not folder.exists():
        return {"skipped": f"{folder} absent"}
    cfg = serializer_config("default")
    grains = [g for g in load_grains(folder) if g.name in names][:batch]
    t = time.perf_counter()
    hulls = [hull_from_config(g.points, cfg, normals=g.normals, name=g.name) for g in grains]
    fit_hulls(hulls, cfg)  # first call compiles
    t_first = time.perf_counter() - t
    t = time.perf_counter()
    hulls = [hull_from_config(g.points, cfg, normals=g.normals, name=g.name) for g in grains]
    fit_hulls(hulls, cfg, seed=1)
    return {"grains": len(grains), "s_per_grain_warm": (time.perf_counter() - t) / len(grains),
            "s_first_call_incl_compile": t_first}


def fit_seconds_alone(cfgs: dict, count: int = 10, seed: int = 0) -> dict[str, list[float]]:
    """Seconds of each of `count` Ottawa-like grains of `mbgen.synth` fitted alone under each
    serializer config in `cfgs` (name -> config), the configs alternating grain by grain so that
    all see the same load.

    Each grain is fitted by itself (hull preparation + `fit_hulls`, as the stage's `fit_grains`
    times it), compile excluded (one warm-up grain per facet bucket, under every config); the fit
    only, not the metrics report. A value of `cfgs` may also be a pair (config, keyword arguments
    of `fit_hulls`), e.g. ``(cfg, {"overlap": False})``.
    """
    from mbgen.io.grains import Grain
    from mbgen.serialize.fit import _bucket, fit_hulls, grain_id, hull_from_config
    from mbgen.synth import make_grains

    grains = [Grain(name=f"ottawa_{i:05d}", points=m.vertices.copy(), normals=m.vertex_normals.copy(), mesh=m, units="um")
              for i, m in enumerate(make_grains("ottawa", count, seed=0))]

    cfgs = {name: v if isinstance(v, tuple) else (v, {}) for name, v in cfgs.items()}

    def fit(g, cfg_kw):
        cfg, kw = cfg_kw
        t = time.perf_counter()
        h = hull_from_config(g.points, cfg, normals=g.normals, seed=seed, name=g.name)
        fit_hulls([h], cfg, seed=seed, grain_ids=[grain_id(g.name)], **kw)
        return time.perf_counter() - t

    # compile outside the timing, once per facet bucket (the kernels' shapes; a grain in a new
    # bucket would otherwise pay its compile, as a stage run does once per bucket)
    buckets = {}
    first = next(iter(cfgs.values()))[0]
    for g in grains:
        h = hull_from_config(g.points, first, normals=g.normals, seed=seed, name=g.name)
        buckets.setdefault(_bucket(len(h.equations)), g)
    for g in buckets.values():
        for cfg in cfgs.values():
            fit(g, cfg)
    sec = {name: [] for name in cfgs}
    for g in grains:
        for name, cfg in cfgs.items():
            sec[name].append(fit(g, cfg))
    return sec


def bench_serialize_alone(count: int = 10, seed: int = 0) -> dict:
    """Median seconds per grain fitted alone on Ottawa-like grains of `mbgen.synth`
    (`fit_seconds_alone`). Baselines in the same run, alternating grain by grain so that all see
    the same load: the same fit with the polish's labels made after the gradient search instead
    of beside it (``fit_hulls(overlap=False)``; the stage's report beside the next batch,
    `fit_batches`, is not in this measure: experiments/bench/host_overheads.py), and without the
    occupancy polish (``occupancy.enabled=false``, the earlier default).
    """
    from mbgen.serialize.fit import serializer_config

    cfg = serializer_config("default")
    cfgs = {"default": cfg, "in_turn": (cfg, {"overlap": False}),
            "no_polish": serializer_config("default", {"occupancy": {"enabled": False}})}
    sec = fit_seconds_alone(cfgs, count, seed)
    return {"grains": count, **{f"{name}_s_median": float(np.median(v)) for name, v in sec.items()},
            **{f"{name}_s_max": float(np.max(v)) for name, v in sec.items()}}


def main_serialize() -> None:
    r = bench_serialize_kernel()
    print("serialize kernel (G=8 grains, P=32, m=2000, n=40):")
    print(f"  baseline NumPy loop per individual : {r['numpy_pairs_per_s']:.3g} pairs/s")
    print(f"  ours JAX batched float32           : {r['jax_pairs_per_s']:.3g} pairs/s"
          f"  ({r['speedup']:.1f}x, max rel err {r['max_rel_err']:.1e})")
    print("scaling (P=32):  G     m    n   NumPy pairs/s   JAX pairs/s   speedup")
    for row in bench_serialize_scaling():
        print(f"               {row['G']:3d} {row['m']:5d} {row['n']:4d}   {row['numpy_pairs_per_s']:.3g}"
              f"        {row['jax_pairs_per_s']:.3g}      {row['speedup']:.1f}x")
    d = bench_division_bound()
    print(f"division bound (the kernel's loop, one division + one add per pair, timed in turn with it): "
          f"{d['division_bound_pairs_per_s']:.3g} pairs/s (with a multiply instead: "
          f"{d['multiply_control_pairs_per_s']:.3g}); the kernel {d['kernel_pairs_per_s']:.3g} pairs/s, "
          f"{100 * d['of_bound']:.0f} % of the bound")
    g = bench_serialize_grain()
    print("serialize one grain (default config, real stones, batched):", g)
    a = bench_serialize_alone()
    print(f"serialize one grain alone ({a['grains']} Ottawa-like grains, fit only, compile excluded): "
          f"default {a['default_s_median']:.2f} s/grain median (max {a['default_s_max']:.2f}); "
          f"baseline with the polish's labels made in turn {a['in_turn_s_median']:.2f} s/grain (max {a['in_turn_s_max']:.2f}); "
          f"baseline without the occupancy polish {a['no_polish_s_median']:.2f} s/grain (max {a['no_polish_s_max']:.2f}); "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return {**r, **{f"bound_{a}": b for a, b in d.items()}, **{f"grain_{a}": b for a, b in g.items()},
            **{f"alone_{k}": v for k, v in a.items()}}


# ---------------------------------------------------------------- end serialize ----------------


# ---------------------------------------------------------------------------------------------
# device: the JAX-heavy work (serialize, train) on the accelerator JAX finds, beside the CPU, in
# one run. Each workload and platform runs in a fresh process (JAX picks its platform at start).
# ---------------------------------------------------------------------------------------------

_DEVICE_CHILD = r"""
import json, sys, time
import numpy as np
import jax
what, size = sys.argv[1], int(sys.argv[2])
device = jax.devices()[0]
out = {"what": what, "size": size, "platform": device.platform, "device": str(device.device_kind)}
if what == "serialize":
    from mbgen.io.grains import Grain
    from mbgen.serialize.fit import fit_grains, serializer_config
    from mbgen.synth import make_grains
    cfg = serializer_config("default")
    grains = [Grain(name=f"ottawa_{i:05d}", points=m.vertices.copy(), normals=m.vertex_normals.copy(), mesh=m, units="um")
              for i, m in enumerate(make_grains("ottawa", size, seed=0))]
    B = max(int(cfg.batch), 1)
    t = time.perf_counter()
    res = [r for i in range(0, size, B) for r in fit_grains(grains[i:i + B], cfg, seed=0)]
    out["seconds"] = time.perf_counter() - t  # compiles included, as a stage run pays them
    out["per_unit"] = out["seconds"] / size
    out["median_iou"] = float(np.nanmedian([r["metrics"]["iou"] for r in res]))
elif what == "train":
    import dataclasses
    from mbgen.bench import _compose, vae_parents
    from mbgen.vae.train import build_trainer
    cfg = _compose()
    chunk = min(int(cfg.train.scan_steps), size)
    tcfg = dataclasses.replace(cfg.train, steps=size, scan_steps=chunk)
    desc = vae_parents(64, cfg.model.n_control)
    trainer = build_trainer(desc, cfg.model, tcfg)
    state = trainer.init_state()
    t = time.perf_counter()
    state, m = trainer.run_chunk(state, chunk)
    jax.block_until_ready(m["loss"])
    out["compile_s"] = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(size // chunk):
        state, m = trainer.run_chunk(state, chunk)
    jax.block_until_ready(m["loss"])
    steps = (size // chunk) * chunk
    out["seconds"] = time.perf_counter() - t
    out["per_unit"] = out["seconds"] / steps
    out["steps"] = steps
print(json.dumps(out))
"""


def bench_device(*, grains: int = 290, steps: int = 20_000, avatars: int = 1000, out: str = "bench_device.json") -> dict:
    """Serialize (`grains` Ottawa-like grains, default serializer, compiles included) and train
    (`steps` VAE steps of the default training, compile apart) on the device JAX finds, each beside
    the CPU (JAX_PLATFORMS=cpu) in the same run; the feature measurement (NumPy only, no device
    path) once on the CPU. Writes every figure to `out` (JSON).
    """
    # asked in a child: a GPU initialised here would hold most of its memory through the children's runs
    probe = "import jax; d = jax.devices()[0]; print(d.platform); print(d.device_kind)"
    platform, kind = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                                    check=True).stdout.split("\n")[:2]
    env_cpu = {**os.environ, "JAX_PLATFORMS": "cpu"}
    platforms = [("cpu", env_cpu)] + ([] if platform == "cpu" else [(platform, dict(os.environ))])
    rows = []
    for what, size in (("serialize", grains), ("train", steps)):
        for name, env in platforms:
            res = subprocess.run([sys.executable, "-c", _DEVICE_CHILD, what, str(size)], capture_output=True,
                                 text=True, env=env, check=False)
            if res.returncode != 0:
                raise RuntimeError(f"bench device: {what} on {name} failed:\n{res.stderr[-3000:]}")
            rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    c0, t0 = _cpu(), time.perf_counter()
    from mbgen.features import shape_features_many

    shape_features_many(bench_avatars(avatars), workers=2)
    rows.append({"what": "features", "size": avatars, "platform": "cpu", "device": "numpy",
                 "seconds": time.perf_counter() - t0, "cpu_seconds": _cpu() - c0})
    rows[-1]["per_unit"] = rows[-1]["seconds"] / avatars
    load = os.getloadavg()[0]
    print(f"device JAX finds: {platform} ({kind}); load average {load:.1f} on {os.cpu_count()} cores")
    if platform == "cpu":
        print("  no accelerator: the CPU figures only (nothing to compare them with)")
    units = {"serialize": "s/grain (compiles included)", "train": "ms/step", "features": "s/1000 avatars"}
    scale = {"serialize": 1.0, "train": 1e3, "features": 1000.0}
    for what in ("serialize", "train", "features"):
        mine = [r for r in rows if r["what"] == what]
        figures = "   ".join(f"{r['platform']} {scale[what] * r['per_unit']:9.3f}" for r in mine)
        print(f"  {what:9s} size {mine[0]['size']:6d}: {figures}  {units[what]}")
    result = {"device": f"{platform} ({kind})", "load_average": load, "rows": rows}
    Path(out).write_text(json.dumps(result, indent=1))
    print(f"  written to {out}")
    return {"out": str(out)}




BENCHMARKS = {
    "prior": bench_prior,
    "segment": bench_segment,
    "vae": bench_vae,
    "features": bench_features,
    "select": bench_select,
    "mesh_grid": bench_mesh_grid,
    "novelty": bench_novelty,
    "evaluate": bench_evaluate,
    "serialize": main_serialize,
    "device": bench_device,
}


def _value(text: str):
    if "," in text:
        return tuple(_value(t) for t in text.split(",") if t)
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def main(argv: list[str] | None = None) -> None:
    """`python -m mbgen.bench NAME [value ...] [key=value ...]` (positional values fill the parameters in order)."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in BENCHMARKS:
        print("benchmarks:", ", ".join(BENCHMARKS), "\nusage: python -m mbgen.bench NAME [value ...] [key=value ...]")
        return
    args = [_value(a) for a in argv[1:] if "=" not in a]
    kwargs = dict(a.split("=", 1) for a in argv[1:] if "=" in a)
    result = BENCHMARKS[argv[0]](*args, **{k: _value(v) for k, v in kwargs.items()})
    if isinstance(result, dict):
        print(f"[{argv[0]}] " + json.dumps({k: v for k, v in result.items() if isinstance(v, (int, float, str))}))


if __name__ == "__main__":
    main()
