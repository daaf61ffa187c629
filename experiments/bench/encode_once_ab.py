"""The scanned train step, encoding each training row once (the trainer since 6a2b987) against
encoding every batch row, alternating chunk by chunk in one process (the bench's random parents).

    python experiments/bench/encode_once_ab.py [N_PARENTS=24]
"""
import dataclasses, time, sys
import jax, numpy as np
from mbgen.bench import _compose, vae_parents
from mbgen.vae.train import build_trainer
n_par = int(sys.argv[1]) if len(sys.argv) > 1 else 24
cfg = _compose(); tcfg = dataclasses.replace(cfg.train, steps=20000, scan_steps=200)
desc = vae_parents(n_par, cfg.model.n_control)
tr = {"once": build_trainer(desc, cfg.model, tcfg), "every": build_trainer(desc, cfg.model, tcfg, encode_once=False)}
st = {k: t.init_state() for k, t in tr.items()}
def run(k):
    t0 = time.perf_counter(); st[k], m = tr[k].run_chunk(st[k], 200); jax.block_until_ready(m["loss"]); return (time.perf_counter() - t0) / 200 * 1e3
for k in tr: run(k)
res = {k: [] for k in tr}
for i in range(6):
    for k in (("once", "every") if i % 2 == 0 else ("every", "once")): res[k].append(run(k))
for k, v in res.items(): print(k, "ms/step median %.2f min %.2f" % (np.median(v), np.min(v)), [round(x, 1) for x in v])
