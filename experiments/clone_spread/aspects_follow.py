"""Does the decoder follow the aspects it is given? CSF / D_ns spread and the decoded aspect ratios' spread
before and after the copy filter, for three draws of one trained run (600 draws each).

    python experiments/clone_spread/aspects_follow.py RUN [PRIOR:SCALE:FACTORS:JITTER ...]

(default: standard:1:independent:0 aggregate:2:smoothed:0.5 aggregate:1:smoothed:0)

RUN: a finished run folder (serialize/avatars.npz, train/model, evaluate/features_parents.csv).
"all": every valid draw; "kept": after generation's copy filter. "decoded aspect std err": the std of
the decoded control points' aspect ratios (`principal_aspects`) against the parents'; "drawn cond
std": the std of the standardised aspect conditions given to the decoder (1 = the parents').
"""

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from mbgen.features import shape_features_many
from mbgen.metaball import AvatarSet
from mbgen.vae.data import principal_aspects
from roundness import Run, draw_clones  # the same folder: the generate stage's draw, as roundness.py makes it

DRAWS = 600


def std_err(x, ref) -> str:
    # each array's own .std(): ddof 1 for the feature tables (pandas), 0 for the aspect arrays (NumPy)
    return f"{100 * (x.std() / ref.std() - 1):+.1f}"


DEFAULT_DRAWS = [("standard", 1, "independent", 0), ("aggregate", 2, "smoothed", 0.5), ("aggregate", 1, "smoothed", 0.0)]


def main(run: Path, draws=DEFAULT_DRAWS):
    r = Run.load(run)
    pf = pd.read_csv(run / "evaluate" / "features_parents.csv")
    pa = principal_aspects(r.desc)
    for prior, scale, kind, j in draws:
        d, c, ok, copy = draw_clones(r, DRAWS, prior, scale, kind, j)
        f = shape_features_many(AvatarSet.from_descriptors(d[ok]), workers=1, errors="nan")
        ca = principal_aspects(d[ok])
        print(f"{prior} x{scale} {kind} j{j}: CSF std err all {std_err(f.CSF, pf.CSF)} kept {std_err(f.CSF[~copy], pf.CSF)}; "
              f"Dns all {std_err(f.Dns, pf.Dns)} kept {std_err(f.Dns[~copy], pf.Dns)}; "
              f"decoded aspect std err (a1, a2) all {std_err(ca[:, 0], pa[:, 0])}, {std_err(ca[:, 1], pa[:, 1])}; "
              f"drawn cond std {np.asarray(c).std(0).round(2) if c is not None else None}; copies {copy.sum()}", flush=True)


if __name__ == "__main__":
    specs = [a.split(":") for a in sys.argv[2:]]
    main(Path(sys.argv[1]), [(p, float(s), k, float(j)) for p, s, k, j in specs] or DEFAULT_DRAWS)
