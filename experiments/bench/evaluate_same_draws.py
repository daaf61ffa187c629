"""The evaluate stage's validity checks and novelty searches on the same draws, old tree or new.

    PYTHONPATH=<tree>/src python experiments/bench/evaluate_same_draws.py RUN OUT.pkl
    python experiments/bench/evaluate_same_draws.py --compare A.pkl B.pkl

RUN: a finished run folder (serialize/avatars.npz, generate/clones.npz). The gaussian baseline is
drawn as the stage draws it (seed 0, the default validity options); every draw its validity check
saw is recorded, then `check_solids` runs again on all of them, timed. Then the jitter baseline,
and `nearest_descriptors` / `nearest_shapes` of the clones and both baselines against the parents
(and the parents' own leave-one-out search), timed together. OUT.pkl keeps the accepted set and
the indices and distances; --compare says whether two files hold the same bits.
"""
import pickle
import sys
import time

import numpy as np


def measure(run, out):
    import mbgen.compare as C
    import mbgen.generate as G
    from mbgen.metaball import AvatarSet

    parents = AvatarSet.load(f"{run}/serialize/avatars.npz")
    clones = AvatarSet.load(f"{run}/generate/clones.npz")
    opts = dict(resolution=24, coarse=16, fine=64, max_pieces=1)  # conf/generate's validate
    seen, check = [], G.check_solids

    def spy(desc, **kw):
        seen.append(np.array(desc, np.float32))
        return check(desc, **kw)

    G.check_solids = spy
    rng = np.random.default_rng(0)
    g = C.gaussian_baseline(parents, 200, rng, variance=0.999, validate=opts)
    j = C.jitter_baseline(parents, 200, rng, jitter=0.05, validate=opts)
    G.check_solids = check
    draws = np.concatenate(seen[:-1])  # the gaussian's rounds (the jitter's one round is last)
    t = time.perf_counter()
    valid, why, _ = check(draws, **opts)
    t_check = time.perf_counter() - t
    res = {"valid": valid, "why": why}
    p = parents.physical()
    t = time.perf_counter()
    for name, pop in (("clones", clones), ("gaussian", g), ("jitter", j)):
        res[f"{name}_descriptor"] = C.nearest_descriptors(pop.physical(), p)
        res[f"{name}_shape"] = C.nearest_shapes(pop.physical(), p)
    res["parents"] = C.nearest_descriptors(p, p, exclude_self=True)
    t_nov = time.perf_counter() - t
    print(f"validity check of {len(draws)} gaussian draws: {t_check:.2f} s ({why}, {int(valid.sum())} valid); "
          f"novelty searches: {t_nov:.2f} s")
    with open(out, "wb") as fh:
        pickle.dump(res, fh)


def compare(a, b):
    with open(a, "rb") as fa, open(b, "rb") as fb:
        x, y = pickle.load(fa), pickle.load(fb)
    same = lambda u, v: all(np.array_equal(s, t) for s, t in zip(u, v)) if isinstance(u, tuple) else np.array_equal(u, v)
    bad = [k for k in x if k != "why" and not same(x[k], y[k])] + (["why"] if x["why"] != y["why"] else [])
    print("the same bits" if not bad else f"differ: {bad}")


if __name__ == "__main__":
    if sys.argv[1] == "--compare":
        compare(sys.argv[2], sys.argv[3])
    else:
        measure(sys.argv[1], sys.argv[2])
