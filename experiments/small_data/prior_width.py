"""Copies, pieces and the clones' features against the aggregate prior's width (generate.prior_scale), on one
trained run: 400 draws per width as generation draws them (factors smoothed, jitter 0.5), the first 200 kept.

    python experiments/small_data/prior_width.py RUN SCALE [SCALE ...]
"""
import sys
from pathlib import Path
import jax, numpy as np, pandas as pd
sys.path.insert(0, str(Path(__file__).parents[1] / "clone_spread"))
from roundness import Run, COPY_FACTOR, draw_clones
from mbgen.features import shape_features_many
from mbgen.metaball import AvatarSet
run = Path(sys.argv[1]); r = Run.load(run)
pf = pd.read_csv(run / "evaluate" / "features_parents.csv")
def se(x, ref): return 100 * (np.std(x, ddof=1) / np.std(ref, ddof=1) - 1)
def me(x, ref): return 100 * (np.mean(x) / np.mean(ref) - 1)
for s in [float(a) for a in sys.argv[2:]]:
    d, c, ok, copy = draw_clones(r, 400, "aggregate", s, "smoothed", 0.5)
    kept = np.flatnonzero(ok)[~copy]
    f = shape_features_many(AvatarSet.from_descriptors(d[kept][:200]), workers=1, errors="nan")
    cells = " ".join(f"{k} {me(f[k], pf[k]):+.1f}/{se(f[k], pf[k]):+.1f}" for k in ["A", "CSF", "Dns", "phi", "C"])
    print(f"scale {s}: pieces {100*(1-ok.mean()):.1f} % copies {100*copy.sum()/len(ok):.1f} % of draws; kept {len(kept)}; {cells}", flush=True)
