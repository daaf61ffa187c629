"""Where the clones' extra roundness comes from: the sphericity of decodes of one trained run.

    python experiments/clone_spread/roundness.py RUN [--draws 400]

RUN is a finished run folder (serialize/avatars.npz, train/model). Each row decodes one set of
(z, factors) with the run's model and measures φ with the evaluate stage's mesh
(`mbgen.features.sphericities`, resolution 48); the parents' φ is measured the same way. Rows:

* paired rows (one decode per parent, in the parents' order; "corr" is the correlation of each
  decode's φ with its parent's):
  - ``mu, own f``: z = the parent's posterior mean, its own reach and conditions (aspects);
  - ``mu + sigma eps, own f``: z ~ q(z | x_i), own factors;
  - ``mu, drawn f``: z = μ_i, factors drawn from the parents' fitted normals (generation's
    ``factors=independent``);
  - ``mu, another parent's f``: z = μ_i read with a random other parent's factors;
  - ``0, own f``: z = 0 (the prior's mode), own factors;
* drawn rows (`--draws` clones as generation draws them, then its validity check and copy filter;
  KS against the parents' φ): ``standard independent`` (the default), ``aggregate xS parent jJ``
  and ``aggregate xS smoothed jJ`` (`mbgen.latent_prior`).
"""

import argparse
from pathlib import Path

import jax
import numpy as np
from scipy import stats

from mbgen.features import sphericities
from mbgen.generate import check_solids, decode_latents, draw_clone_factors, reject_copies, sample_factors, sized
from mbgen.latent_prior import sample_prior
from mbgen.metaball import AvatarSet, reach
from mbgen.vae import train as T
from mbgen.vae.data import orient_descriptors

COPY_FACTOR = 0.25  # evaluate.novelty.copy_factor


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--draws", type=int, default=400)
    args = ap.parse_args()
    parents = AvatarSet.load(args.run / "serialize" / "avatars.npz").physical()
    desc = parents.vectors().reshape(len(parents), -1, 4)
    model, st, _ = T.load_model(args.run / "train" / "model")
    mu, logvar = T.encode(model, st, orient_descriptors(desc))
    phi0 = sphericities(desc)
    log_r = np.log(reach(parents.k))
    own_r, own_c = sized(st, log_r), st.conditions(desc) if st.condition_dim else None
    drawn_r, drawn_c = sample_factors(st, jax.random.key(2), len(desc))
    other = np.random.default_rng(0).permutation(len(desc))
    eps = np.asarray(jax.random.normal(jax.random.key(3), mu.shape))
    print(f"{args.run}: {len(desc)} parents, condition {st.condition}, parents' phi {phi0.mean():.4f} ± {phi0.std():.4f}\n")
    print("| set | phi mean err % | phi std err % | corr with parent | KS p | valid | copies (of draws) |")
    print("|---|---|---|---|---|---|---|")

    def row(name, phi, corr="", ks="", valid="", copies=""):
        print(f"| {name} | {100 * (phi.mean() / phi0.mean() - 1):+.2f} | {100 * (phi.std() / phi0.std() - 1):+.1f} | "
              f"{corr} | {ks} | {valid} | {copies} |", flush=True)

    paired = [("mu, own f", mu, own_r, own_c),
              ("mu + sigma eps, own f", mu + np.exp(0.5 * logvar) * eps, own_r, own_c),
              ("mu, drawn f", mu, drawn_r, drawn_c),
              ("mu, another parent's f", mu, own_r if own_r is None else own_r[other], None if own_c is None else own_c[other]),
              ("0, own f", 0 * mu, own_r, own_c)]
    for name, z, r, c in paired:
        phi = sphericities(decode_latents(model, st, np.asarray(z, np.float32), r, c))
        row(name, phi, corr=f"{np.corrcoef(phi, phi0)[0, 1]:.2f}")
    m = args.draws
    for prior, scale, kind, jitter in [("standard", 1.0, "independent", 0.0), ("aggregate", 1.0, "independent", 0.0),
                                       ("aggregate", 2.0, "parent", 0.5), ("aggregate", 2.0, "smoothed", 0.5),
                                       ("aggregate", 1.5, "smoothed", 0.5)]:
        z, pick = sample_prior(jax.random.key(1), m, mu.shape[1], kind=prior, mu=mu, logvar=logvar, scale=scale, with_pick=True)
        r, c = draw_clone_factors(st, jax.random.key(2), z, kind=kind, pick=pick, mu=mu, logvar=logvar, log_reach=log_r,
                                  cond=own_c, prior=prior, jitter=jitter)
        d = decode_latents(model, st, np.asarray(z, np.float32), r, c)
        ok, _, _ = check_solids(d)
        copy = reject_copies(d[ok], desc, COPY_FACTOR)
        phi = sphericities(d[ok][~copy])
        name = f"{prior}" + (f" x{scale:g}" if prior == "aggregate" else "") + f" {kind}" + (f" j{jitter:g}" if jitter else "")
        row(name, phi, ks=f"{stats.ks_2samp(phi0, phi).pvalue:.2g}", valid=f"{ok.sum()} / {m}",
            copies=f"{copy.sum()} ({100 * copy.sum() / m:.1f} %)")


if __name__ == "__main__":
    main()
