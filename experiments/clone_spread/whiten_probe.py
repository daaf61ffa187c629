"""Probe: aspects as a geometric factor. Train an unconditional VAE on aspect-whitened descriptors
(centres in the principal frame divided by [1, s2/s1, s3/s1]); clones: decode z ~ N(0, I), then
stretch by aspects drawn from the parents' fitted normal. Compared with the run's own model."""
import sys, time, numpy as np, jax, pandas as pd
from pathlib import Path
from scipy import stats
from mbgen.metaball import AvatarSet, reach, control_point_spread
from mbgen.vae import train as T
from mbgen.vae.models import VAEConfig
from mbgen.vae.settings import TrainConfig
from mbgen.vae.data import orient_descriptors, principal_aspects
from mbgen.generate import decode_latents, sample_factors, reject_copies, check_solids, sample_latents
from mbgen.features import shape_features_many
from mbgen.compare import compare_populations
run = Path(sys.argv[1]); steps = int(sys.argv[2]); M = 500
parents = AvatarSet.load(run / "serialize/avatars.npz").physical()
desc = orient_descriptors(parents.vectors().reshape(len(parents), -1, 4))
pf = pd.read_csv(run / "evaluate/features_parents.csv")
a = principal_aspects(desc)
off, _ = control_point_spread(desc[..., 0], desc[..., 1:])
w = desc.copy(); w[..., 1:] = off / np.concatenate([np.ones((len(a), 1)), np.exp(a)], 1)[:, None, :]
print("whitened aspects (should be ~0):", np.abs(principal_aspects(w)).max().round(3), flush=True)
t0 = time.time()
vcfg = VAEConfig(n_control=desc.shape[1])
trainer, state, hist = T.fit(w, vcfg, TrainConfig(steps=steps, condition="none", checkpoint_every=0))
model, st = trainer.model(state), trainer.standardizer
print(f"trained {steps} steps in {time.time()-t0:.0f} s; recon {hist['recon'][-100:].mean():.4f} KL {hist['kl'][-100:].mean():.1f}", flush=True)
key = jax.random.key(0)
z = sample_latents(key, M, vcfg.latent)
d = decode_latents(model, st, z, *sample_factors(st, key, M))
am, ac = a.mean(0), np.cov(a, rowvar=False, ddof=0)
ad = np.random.default_rng(0).multivariate_normal(am, ac, M)
doff, _ = control_point_spread(d[..., 0], d[..., 1:])
d[..., 1:] = doff * np.concatenate([np.ones((M, 1)), np.exp(ad)], 1)[:, None, :]
sets = {"whitened": d}
# the run's own model, the same way (standard prior, independent factors)
m0, s0, _ = T.load_model(run / "train/model")
sets["run's model"] = decode_latents(m0, s0, sample_latents(key, M, vcfg.latent), *sample_factors(s0, key, M))
for name, dd in sets.items():
    ok, why, _ = check_solids(dd)
    copy = reject_copies(dd[ok], desc, 0.25)
    f = shape_features_many(AvatarSet.from_descriptors(dd[ok][~copy]), workers=1, errors="nan")
    c = compare_populations(pf, f)
    print(f"{name}: valid {ok.sum()}/{M} ({why}), copies {copy.sum()}")
    print("  mean err %", (100 * (c["mean"] / c.parent_mean - 1)).round(2).to_dict())
    print("  std err % ", (100 * (c["std"] / c.parent_std - 1)).round(1).to_dict())
    print("  KS p      ", {k: float(f"{stats.ks_2samp(pf[k], f[k].dropna()).pvalue:.2g}") for k in ["CSF", "Dns", "phi", "C"]}, flush=True)
