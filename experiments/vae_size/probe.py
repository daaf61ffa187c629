"""One training setting probed on a run's avatars: 1,000 clones from the prior, compared with the parents.

    python experiments/vae_size/probe.py RUN ['{"condition": "aspect"}'] [--reference reconstructions]

RUN is a run folder with serialize/avatars.npz and evaluate/features_parents.csv (e.g. a
`mbgen data=cobble_20` run). The JSON holds overrides of the train stage's defaults as they were
measured here (20,000 steps, size factored, slots matched, recon_weight 1000, no augmentation;
"model": {...} overrides model sizes). Generation is the generate stage's: z ~ N(0, I), sizes
(and, for a conditional model, aspects) drawn from the parents' fitted distributions, invalid
solids rejected (more than one piece), copies of a parent's shape rejected against the parents
(`--reference reconstructions`: against the model's reconstructions of them, the generate stage's
reference before commit 0966857). Prints the rejections, the novelty check, and per feature the
std error, the std ratio (before and after the copy filter) and the mean error. No baselines, no
tracking: a quicker look than the pipeline's evaluate stage, with the same feature code.
"""

import json
import sys
import time

import jax
import numpy as np
import pandas as pd

from mbgen.compare import compare_populations, novelty
from mbgen.features import shape_features_many
from mbgen.generate import check_solids, decode_latents, reject_copies, sample_factors, sample_latents, sized
from mbgen.metaball import AvatarSet, reach
from mbgen.vae import train as T
from mbgen.vae.models import VAEConfig

COUNT = 1000
COPY_FACTOR = 0.25  # evaluate.novelty.copy_factor


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    run, over = args[0], json.loads(args[1]) if len(args) > 1 else {}
    use_recon = "--reference" in sys.argv and sys.argv[sys.argv.index("--reference") + 1] == "reconstructions"
    parents = AvatarSet.load(f"{run}/serialize/avatars.npz").physical()
    pf = pd.read_csv(f"{run}/evaluate/features_parents.csv")
    desc = parents.vectors().reshape(len(parents), -1, 4)
    vcfg = VAEConfig(n_control=desc.shape[1], **over.pop("model", {}))
    base = dict(steps=20000, recon_weight=1000.0, checkpoint_every=0, size="factored", slots="matched")
    augment = T.AugmentConfig(**{"rotations": 0, "shuffle": False, **over.pop("augment", {})})
    base.update(over)
    t0 = time.time()
    trainer, state, hist = T.fit(desc, vcfg, T.TrainConfig.paper(augment=augment, **base))
    model, st = trainer.model(state), trainer.standardizer
    mu, _ = T.encode(model, st, desc)
    key = jax.random.key(0)
    z = sample_latents(key, COUNT, vcfg.latent)
    d = decode_latents(model, st, z, *sample_factors(st, key, COUNT))
    ok, why, _ = check_solids(d)
    ref = desc
    if use_recon:
        ref = decode_latents(model, st, mu, sized(st, np.log(reach(parents.k))), st.conditions(desc) if st.condition_dim else None)
    copy = reject_copies(d[ok], ref, COPY_FACTOR)
    f_all = shape_features_many(AvatarSet.from_descriptors(d[ok]), workers=2, errors="nan")
    c_all = compare_populations(pf, f_all)
    f = f_all[~copy].reset_index(drop=True)
    kept = d[ok][~copy]
    good = f[["A", "V", "phi"]].notna().all(axis=1).to_numpy()
    c = compare_populations(pf, f)
    nov, _ = novelty(pf, f[good].reset_index(drop=True), parents, AvatarSet.from_descriptors(kept[good]))
    print(f"{run.rstrip('/').split('/')[-1]} {args[1] if len(args) > 1 else '{}'}{' (reference: reconstructions)' if use_recon else ''}: "
          f"{time.time() - t0:.0f} s; recon {hist['recon'][-100:].mean():.4f}, KL {hist['kl'][-100:].mean():.1f}, "
          f"active units {T.active_units(mu)}; rejected {why}, copies {int(copy.sum())}; "
          f"shape copy rate {nov['shape_copy_rate']:.3f}, shape NN ratio {nov['shape_nn_ratio']:.2f}")
    print("  std error %          ", (100 * c.std_err).round(1).to_dict())
    print("  std ratio            ", (c["std"] / c.parent_std).round(2).to_dict())
    print("  std ratio, no filter ", (c_all["std"] / c_all.parent_std).round(2).to_dict())
    print("  mean error %         ", (100 * c.mean_err).round(1).to_dict(), flush=True)


if __name__ == "__main__":
    main()
