"""Benchmarks: each figure printed beside a baseline measured in the same run (never timed tests).

Run one block: ``python -m mbgen.bench vae``.
"""

from __future__ import annotations

import sys
import time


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


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    blocks = {"vae": bench_vae}
    for name in argv or list(blocks):
        res = blocks[name]()
        print(f"[{name}]")
        for key, val in res.items():
            print(f"  {key:28s} {val:10.4f}")


if __name__ == "__main__":
    main()
