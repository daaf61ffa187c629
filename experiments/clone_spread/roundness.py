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
import dataclasses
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


@dataclasses.dataclass
class Run:
    """A finished run's parents (physical descriptors), trained model and the parents' posteriors and factors."""

    desc: np.ndarray
    model: object
    st: object
    mu: np.ndarray
    logvar: np.ndarray
    log_r: np.ndarray
    own_c: np.ndarray | None

    @classmethod
    def load(cls, run: Path) -> "Run":
        parents = AvatarSet.load(run / "serialize" / "avatars.npz").physical()
        desc = parents.vectors().reshape(len(parents), -1, 4)
        model, st, _ = T.load_model(run / "train" / "model")
        mu, logvar = T.encode(model, st, orient_descriptors(desc))
        return cls(desc, model, st, mu, logvar, np.log(reach(parents.k)), st.conditions(desc) if st.condition_dim else None)

    def factors(self) -> np.ndarray:
        """The parents' factors f = (log reach, conditions) as the decoder reads them, (N, 1 + C)."""
        return np.concatenate([self.log_r.reshape(-1, 1)] + ([self.own_c] if self.own_c is not None else []), 1)

    def decode(self, z, f) -> np.ndarray:
        """Descriptors of latents z (count, L) read with factors f (count, 1 + C), anomaly-cleaned (a size-factored model)."""
        return decode_latents(self.model, self.st, np.asarray(z, np.float32), np.exp(np.asarray(f)[:, 0]),
                              np.asarray(f)[:, 1:].astype(np.float32) if self.own_c is not None else None)


def draw_clones(r: Run, count: int, prior: str, scale: float, kind: str, jitter: float):
    """`count` clones drawn as the generate stage draws them (`generate.prior`, `prior_scale`,
    `factors`, `factor_jitter`), fixed keys: (descriptors, drawn conditions, valid, copies among the valid)."""
    z, pick = sample_prior(jax.random.key(1), count, r.mu.shape[1], kind=prior, mu=r.mu, logvar=r.logvar, scale=scale,
                           with_pick=True)
    reach_, cond = draw_clone_factors(r.st, jax.random.key(2), z, kind=kind, pick=pick, mu=r.mu, logvar=r.logvar,
                                      log_reach=r.log_r, cond=r.own_c, prior=prior, jitter=jitter)
    d = decode_latents(r.model, r.st, np.asarray(z, np.float32), reach_, cond)
    ok, _, _ = check_solids(d)
    return d, cond, ok, reject_copies(d[ok], r.desc, COPY_FACTOR)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--draws", type=int, default=400)
    args = ap.parse_args()
    parents = Run.load(args.run)
    model, st, desc, mu, logvar, own_c = parents.model, parents.st, parents.desc, parents.mu, parents.logvar, parents.own_c
    phi0 = sphericities(desc)
    own_r = sized(st, parents.log_r)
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
        d, _, ok, copy = draw_clones(parents, m, prior, scale, kind, jitter)
        phi = sphericities(d[ok][~copy])
        name = f"{prior}" + (f" x{scale:g}" if prior == "aggregate" else "") + f" {kind}" + (f" j{jitter:g}" if jitter else "")
        row(name, phi, ks=f"{stats.ks_2samp(phi0, phi).pvalue:.2g}", valid=f"{ok.sum()} / {m}",
            copies=f"{copy.sum()} ({100 * copy.sum() / m:.1f} %)")


if __name__ == "__main__":
    main()
