"""Benchmarks: each prints our figure beside a baseline measured in the same run (never timed tests).

Run one with ``python -m mbgen.bench NAME [key=value ...]`` (a value with commas is a tuple, e.g.
``python -m mbgen.bench segment sizes=256,512``); ``python -m mbgen.bench`` lists them.
Each area keeps its benchmark in its own block below; BENCHMARKS at the end names them all.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CONF = Path(__file__).parent / "conf"


# ---------------------------------------------------------------------------------------------
# segment (issue 3): seconds and peak memory of segment_volume on uint16 volumes of n³ voxels,
# beside Otsu + connected-component labelling of the same volume (the least a segmenter does).
# Each size runs in a fresh process so that its peak resident memory is its own.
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
if which == "baseline":
    lab, count = ndimage.label(vol > threshold_otsu(vol))
else:
    res = segment_volume(vol, voxel_size=16.0, denoise="gaussian", markers="peak_local_max", min_distance=140.0)
    count = res.report["grains"]
sec = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
print(json.dumps({"n": n, "which": which, "seconds": sec, "peak_gib": peak / 2**20, "input_peak_gib": base / 2**20, "grains": int(count)}))
"""


def bench_segment(*, sizes=(256, 512)) -> list[dict]:
    """Segment seconds and peak resident memory (GiB) for n³ uint16 volumes, ours vs baseline."""
    rows = []
    for n in (sizes,) if isinstance(sizes, int) else sizes:
        for which in ("baseline", "segment"):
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
    from omegaconf import OmegaConf

    from mbgen.prior import check_prior, moment_estimate

    pc = OmegaConf.load(CONF / "prior_check" / "default.yaml")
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


# --- VAE training and generation (issue 6) -------------------------------------------------------


def bench_vae(*, n_parents: int = 24, chunk: int = 200, plain_steps: int = 100, repeat: int = 3, clones: int = 1000) -> dict:
    """Training steps per second at the paper's sizes (batch 64) and decoding 1,000 clones.

    Three ways to run the same step (paper sizes 160-1024-512-256-128, latent 128, Adam 1e-4,
    9 rotations, shuffling): the textbook ``nnx.jit`` step with ``nnx.Optimizer`` and a host-drawn
    batch (the baseline), our pure jitted step called once per step, and `chunk` steps folded into
    one compiled call with ``lax.scan`` (what `mbgen.vae.train.fit` runs).
    """
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax
    from flax import nnx

    from mbgen.generate import check_solids, decode_latents, sample_latents
    from mbgen.vae.models import VAE, VAEConfig
    from mbgen.vae.train import TrainConfig, Trainer, vae_loss
    from mbgen.vae.data import Standardizer, augment_rotations

    rng = np.random.default_rng(0)
    desc = np.concatenate([rng.uniform(0.01, 0.05, (n_parents, 40, 1)), rng.normal(0, 0.15, (n_parents, 40, 3))], -1)
    vcfg, tcfg = VAEConfig(), TrainConfig(steps=20_000, batch_size=64, scan_steps=chunk)
    data = augment_rotations(desc, jax.random.key(1), tcfg.rotations)
    st = Standardizer.fit(data)
    trainer = Trainer(vcfg, tcfg, data, st)
    out = {}

    # baseline: nnx.jit + nnx.Optimizer, a batch drawn on the host each step
    model = VAE(vcfg, rngs=nnx.Rngs(0))
    opt = nnx.Optimizer(model, optax.adam(tcfg.learning_rate), wrt=nnx.Param)
    flat = st.transform(data.reshape(len(data), -1)).astype(np.float32)

    @nnx.jit
    def nnx_step(model, opt, batch, key, beta):
        def loss_fn(m):
            x_hat, mu, logvar = m(batch, key)
            return vae_loss(batch, x_hat, mu, logvar, beta)[0]

        loss, grads = nnx.value_and_grad(loss_fn)(model)
        opt.update(model, grads)
        return loss

    def run_nnx():
        loss = None
        for i in range(plain_steps):
            b = flat[rng.integers(0, len(flat), 64)]
            loss = nnx_step(model, opt, jnp.asarray(b), jax.random.key(i), 1.0)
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
    out["nnx_jit_20k_steps_s"] = 20_000 * out["nnx_jit_ms_per_step"] / 1e3

    m = trainer.model(state)
    z = sample_latents(jax.random.key(3), clones, vcfg.latent)
    decode_latents(m, st, z)
    out["decode_1000_s"] = _timeit(lambda: decode_latents(m, st, z), repeat) * 1000 / clones
    d = decode_latents(m, st, z)
    check_solids(d[:16])
    out["check_1000_s"] = _timeit(lambda: check_solids(d), 1) * 1000 / clones
    return out


BENCHMARKS = {
    "prior": bench_prior,
    "segment": bench_segment,
    "vae": bench_vae,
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
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in BENCHMARKS:
        print("benchmarks:", ", ".join(BENCHMARKS), "\nusage: python -m mbgen.bench NAME [key=value ...]")
        return
    kwargs = dict(a.split("=", 1) for a in argv[1:])
    BENCHMARKS[argv[0]](**{k: _value(v) for k, v in kwargs.items()})


if __name__ == "__main__":
    main()
