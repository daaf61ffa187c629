"""A plain jitted MLP training step at the VAE's sizes (162-1024-512-256-128 | 128-256-512-1024-160,
batch 64, SGD), to tell the VM's matrix-product speed from our step's overheads, and to try XLA CPU flags.

    python experiments/bench/mlp_step.py                     # prints ms/step and GFLOP/s
    XLA_FLAGS=--xla_cpu_use_xnnpack=true python experiments/bench/mlp_step.py

FLOPs: 2 x 3 (forward, two backward products) x batch x sum of the layers' in x out. Also prints
one 64 x 1024 x 1024 float32 product, 200 calls, in XLA and in NumPy's BLAS.
"""
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

SIZES = [162, 1024, 512, 256, 128, 256, 256, 512, 1024, 160]
STEPS = 300


def matmul():
    a, w = np.random.rand(64, 1024).astype(np.float32), np.random.rand(1024, 1024).astype(np.float32)
    f = jax.jit(lambda a, w: a @ w)
    f(a, w).block_until_ready()
    for name, call in (("XLA", lambda: f(a, w).block_until_ready()), ("NumPy", lambda: a @ w)):
        t = time.perf_counter()
        for _ in range(200):
            call()
        dt = (time.perf_counter() - t) / 200
        print(f"64 x 1024 x 1024 product, {name}: {1e3 * dt:.2f} ms, {2 * 64 * 1024 * 1024 / dt / 1e9:.0f} GFLOP/s")


def main():
    key = jax.random.PRNGKey(0)
    ws = [jax.random.normal(key, (a, b)) * 0.01 for a, b in zip(SIZES[:-1], SIZES[1:])]
    x, y = jnp.ones((64, SIZES[0])), jnp.ones((64, SIZES[-1]))

    def loss(ws, x):
        h = x
        for w in ws[:-1]:
            h = jax.nn.relu(h @ w)
        return jnp.mean((h @ ws[-1] - y) ** 2)

    @jax.jit
    def step(ws, x):
        g = jax.grad(loss)(ws, x)
        return [w - 1e-4 * gi for w, gi in zip(ws, g)]

    ws = step(ws, x)
    jax.block_until_ready(ws)
    t = time.perf_counter()
    for _ in range(STEPS):
        ws = step(ws, x)
    jax.block_until_ready(ws)
    dt = (time.perf_counter() - t) / STEPS
    flops = 2 * 3 * 64 * sum(a * b for a, b in zip(SIZES[:-1], SIZES[1:]))
    print(f"XLA_FLAGS='{os.environ.get('XLA_FLAGS', '')}': {1e3 * dt:.2f} ms/step, {flops / dt / 1e9:.0f} GFLOP/s")


if __name__ == "__main__":
    matmul()
    main()
