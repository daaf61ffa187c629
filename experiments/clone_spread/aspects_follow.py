"""Does the decoder follow the aspects it is given? CSF / D_ns spread and the decoded aspect ratios' spread
before and after the copy filter, for three draws of one trained run (600 draws each).

    python experiments/clone_spread/aspects_follow.py RUN

RUN: a finished run folder (serialize/avatars.npz, train/model, evaluate/features_parents.csv).
"all": every valid draw; "kept": after generation's copy filter. "decoded aspect std err": the std of
the decoded control points' aspect ratios (`principal_aspects`) against the parents'; "drawn cond
std": the std of the standardised aspect conditions given to the decoder (1 = the parents').
"""
import sys, numpy as np, jax, pandas as pd
from pathlib import Path
from mbgen.metaball import AvatarSet, reach
from mbgen.vae import train as T
from mbgen.vae.data import orient_descriptors, principal_aspects
from mbgen.generate import decode_latents, draw_clone_factors, reject_copies, check_solids
from mbgen.latent_prior import sample_prior
from mbgen.features import shape_features_many
run = Path(sys.argv[1]); M = 600
parents = AvatarSet.load(run / "serialize/avatars.npz").physical()
desc = parents.vectors().reshape(len(parents), -1, 4)
pf = pd.read_csv(run / "evaluate/features_parents.csv")
model, st, _ = T.load_model(run / "train/model")
mu, logvar = T.encode(model, st, orient_descriptors(desc))
log_r = np.log(reach(parents.k)); own_c = st.conditions(desc)
pa = principal_aspects(desc)
for prior, scale, kind, j in [("standard", 1, "independent", 0), ("aggregate", 2, "smoothed", 0.5), ("aggregate", 1, "smoothed", 0.0)]:
    z, pick = sample_prior(jax.random.key(1), M, mu.shape[1], kind=prior, mu=mu, logvar=logvar, scale=scale, with_pick=True)
    r, c = draw_clone_factors(st, jax.random.key(2), z, kind=kind, pick=pick, mu=mu, logvar=logvar, log_reach=log_r, cond=own_c, prior=prior, jitter=j)
    d = decode_latents(model, st, np.asarray(z, np.float32), r, c)
    ok, _, _ = check_solids(d); copy = reject_copies(d[ok], desc, 0.25)
    f = shape_features_many(AvatarSet.from_descriptors(d[ok]), workers=1, errors="nan")
    ca = principal_aspects(d[ok])
    def e(x, ref): return f"{100*(x.std()/ref.std()-1):+.1f}"
    print(f"{prior} x{scale} {kind} j{j}: CSF std err all {e(f.CSF, pf.CSF)} kept {e(f.CSF[~copy], pf.CSF)}; Dns all {e(f.Dns, pf.Dns)} kept {e(f.Dns[~copy], pf.Dns)}; "
          f"decoded aspect std err (a1, a2) all {e(ca[:,0], pa[:,0])}, {e(ca[:,1], pa[:,1])}; drawn cond std {np.asarray(c).std(0).round(2) if c is not None else None}; copies {copy.sum()}", flush=True)
