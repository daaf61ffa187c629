"""Over-dispersed aspect conditions (probe, negative): scale the drawn conditions' deviations from the
parents' mean by a gain g, fitted so that the decoded aspects spread as the parents' do, and compare.

    python experiments/clone_spread/condition_gain.py RUN

RUN: a finished run folder (as roundness.py reads it). Three fixed-point steps of g on 512 draws,
then 600 draws at g = 1 and at the fitted g (generate's default draw otherwise: aggregate x2,
smoothed factors, jitter 0.5), through the validity check and the copy filter.
"""
import sys
from pathlib import Path
import jax, numpy as np, pandas as pd
sys.path.insert(0, str(Path(__file__).parent))
from roundness import Run, COPY_FACTOR
from mbgen.features import shape_features_many
from mbgen.metaball import AvatarSet
from mbgen.vae.data import principal_aspects
from mbgen.generate import check_solids, decode_latents, draw_clone_factors, reject_copies
from mbgen.latent_prior import sample_prior

run = Path(sys.argv[1]); r = Run.load(run)
pf = pd.read_csv(run / "evaluate" / "features_parents.csv")
pa = principal_aspects(r.desc)
def draw(n, gain, key=1):
    z, pick = sample_prior(jax.random.key(key), n, r.mu.shape[1], kind="aggregate", mu=r.mu, logvar=r.logvar, scale=2.0, with_pick=True)
    reach_, cond = draw_clone_factors(r.st, jax.random.key(key + 1), z, kind="smoothed", pick=pick, mu=r.mu, logvar=r.logvar,
                                      log_reach=r.log_r, cond=r.own_c, prior="aggregate", jitter=0.5)
    m = np.asarray(r.own_c).mean(0)
    cond = m + np.asarray(gain) * (np.asarray(cond) - m)
    return decode_latents(r.model, r.st, np.asarray(z, np.float32), reach_, cond.astype(np.float32))
def se(x, ref): return 100 * (np.std(x) / np.std(ref) - 1)
g = np.ones(2)
for it in range(3):
    d = draw(512, g, key=101 + 2 * it)
    ca = principal_aspects(d)
    ratio = np.array([np.std(ca[:, k]) / np.std(pa[:, k]) for k in range(2)])
    print("iter", it, "gain", g.round(3), "decoded aspect std ratio", ratio.round(3), flush=True)
    g = g / ratio
for gain in (np.ones(2), g):
    d = draw(600, gain)
    ok, _, _ = check_solids(d); copy = reject_copies(d[ok], r.desc, COPY_FACTOR)
    f = shape_features_many(AvatarSet.from_descriptors(d[ok]), workers=1, errors="nan")
    ca = principal_aspects(d[ok])
    print(f"gain {gain.round(3)}: valid {ok.sum()} copies {copy.sum()}; CSF std err all {se(f.CSF, pf.CSF):+.1f} kept {se(f.CSF[~copy], pf.CSF):+.1f}; "
          f"CSF mean err kept {100*(f.CSF[~copy].mean()/pf.CSF.mean()-1):+.2f}; Dns kept {se(f.Dns[~copy], pf.Dns):+.1f}; phi kept mean {100*(f.phi[~copy].mean()/pf.phi.mean()-1):+.2f} std {se(f.phi[~copy], pf.phi):+.1f}; "
          f"aspects {se(ca[:,0], pa[:,0]):+.1f} {se(ca[:,1], pa[:,1]):+.1f}", flush=True)
