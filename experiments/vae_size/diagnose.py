"""Why prior samples are too uniform: reconstructions, prior samples and aggregate-posterior samples
of one model with the earlier defaults (train.size=joint, slots sorted, 3,000 steps), side by side.

    python experiments/vae_size/diagnose.py RUN [steps] [clones]

RUN is a run folder with serialize/avatars.npz and evaluate/features_parents.csv (e.g. a
`mbgen data=cobble_20` run). Prints, per population, the clones' std over the parents' std per
feature, the mean errors, and the novelty check; then how size relates to shape in the parents.
"""

import sys

import numpy as np
import pandas as pd

from mbgen.compare import compare_populations, novelty
from mbgen.features import shape_features_many
from mbgen.generate import check_solids, clip_negative_weights
from mbgen.metaball import AvatarSet, reach
from mbgen.vae import train as T
from mbgen.vae.models import VAEConfig


def main():
    run = sys.argv[1]
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 3000
    count = int(sys.argv[3]) if len(sys.argv) > 3 else 200
    parents = AvatarSet.load(f"{run}/serialize/avatars.npz").physical()
    pf = pd.read_csv(f"{run}/evaluate/features_parents.csv")
    desc = parents.vectors().reshape(len(parents), -1, 4)
    vcfg = VAEConfig(n_control=desc.shape[1])
    tcfg = T.TrainConfig.paper(steps=steps, recon_weight=1000.0, checkpoint_every=0,
                               augment=T.AugmentConfig(rotations=0, shuffle=False))
    trainer, state, hist = T.fit(desc, vcfg, tcfg)
    model, st = trainer.model(state), trainer.standardizer
    mu, logvar = T.encode(model, st, desc)
    print(f"trained {steps} steps: recon {hist['recon'][-100:].mean():.4f}, KL {hist['kl'][-100:].mean():.2f}, "
          f"posterior sigma mean {np.exp(0.5 * logvar).mean():.2f}")
    rng = np.random.default_rng(0)

    def report(name, z):
        d = clip_negative_weights(T.decode(model, st, z))
        ok, why, _ = check_solids(d)
        d = d[ok]
        f = shape_features_many(AvatarSet.from_descriptors(d), workers=2, errors="nan")
        keep = f[["A", "V", "phi"]].notna().all(axis=1).to_numpy()
        c = compare_populations(pf, f)
        nov, _ = novelty(pf, f[keep].reset_index(drop=True), parents, AvatarSet.from_descriptors(d[keep]))
        print(f"{name}: rejected {why}; copy rate {nov['descriptor_copy_rate']:.3f} (shape {nov['shape_copy_rate']:.3f})")
        print("   std / parents' std", (c["std"] / c.parent_std).round(2).to_dict())
        print("   mean error %", (100 * c.mean_err).round(1).to_dict(), flush=True)

    report("reconstructions", mu)
    report("prior N(0, I)", rng.standard_normal((count, vcfg.latent)))
    i = rng.integers(0, len(mu), count)
    report("aggregate posterior", mu[i] + np.exp(0.5 * logvar[i]) * rng.standard_normal((count, vcfg.latent)))
    log_v = np.log(pf["V"].to_numpy())
    print("corr(log reach, log V / 3):", round(float(np.corrcoef(np.log(reach(parents.k)), log_v / 3)[0, 1]), 4))
    for name in ("phi", "C", "CSF", "Dns"):
        print(f"corr(log V, {name}):", round(float(np.corrcoef(log_v, pf[name])[0, 1]), 2))


if __name__ == "__main__":
    main()
