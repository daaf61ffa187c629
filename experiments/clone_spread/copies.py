"""Copy and validity rates of drawn clones, and the latent usage, of one trained run (issue #19 item 3).

For each (prior, factors) pair: `--count` draws as generation makes them (`mbgen.latent_prior`,
`mbgen.generate.draw_clone_factors`), passed through generation's validity check and copy
filter; no shape features, so it takes a minute where run.py takes several. The latent usage is
the prior check's: active units (Var_i μ_id > 0.01, Burda et al. 2016) and the mean per-grain
KL(q(z | x_i) || N(0, I)) in nats, from the parents' saved encoder posteriors. Usage:

    python experiments/clone_spread/copies.py RUN_DIR [--count 1000] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from mbgen.generate import check_solids, decode_latents, draw_clone_factors, reject_copies
from mbgen.latent_prior import sample_prior
from mbgen.vae.train import load_model

PAIRS = (("standard", "independent"), ("standard", "conditional"), ("aggregate", "independent"),
         ("aggregate", "conditional"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--copy-factor", type=float, default=0.25)
    args = ap.parse_args(argv)
    model_dir = args.run_dir / "train" / "model"
    model, st, _ = load_model(model_dir)
    with np.load(model_dir / "latents.npz") as z:
        mu, logvar, reach, cond, parents = z["mu"], z["logvar"], z["reach"], z["cond"], z["desc"]
    kl = 0.5 * (mu**2 + np.exp(logvar) - 1 - logvar)
    out = {"active_units": int((mu.var(axis=0) > 0.01).sum()), "dims": int(mu.shape[1]),
           "kl_per_grain": float(kl.sum(axis=1).mean()), "sets": {}}
    key = jax.random.key(args.seed)
    for prior, factors in PAIRS:
        z, pick = sample_prior(key, args.count, mu.shape[1], kind=prior, mu=mu, logvar=logvar, with_pick=True)
        r, c = draw_clone_factors(st, key, z, kind=factors, pick=pick, mu=mu, logvar=logvar, log_reach=np.log(reach),
                                  cond=cond, prior=prior)
        d = decode_latents(model, st, z, r, c)
        ok, why, _ = check_solids(d, resolution=24, coarse=16, fine=64, max_pieces=1)
        copies = int(reject_copies(d[ok], parents, args.copy_factor).sum()) if ok.any() else 0
        out["sets"][f"{prior}/{factors}"] = {"drawn": args.count, "valid": int(ok.sum()), "copies": copies,
                                             "copies_of_drawn": copies / args.count, **why}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
