"""Where the delivered clones' spread is lost: in the pool `select_matched` chooses from, or in the choice.

Two steps (experiments/small_data/README.md, "Stretched copies for the smallest sets"):

    # 1. the generate stage of a finished run R (a copy of its segment/, serialize/ and train/), with
    #    select_matched patched to save its pool to R/pool.npz (the mbgen overrides follow `capture`)
    python experiments/small_data/pool_choice.py capture R experiment=paper_datasets data=ottawa_10 seed=0 \
        run_dir=R tracking=off generate.arithmetic.enabled=false generate.targeted.enabled=false 'stages=[generate]'
    # 2. the pool's and the parents' mesh descriptors and features, and the choice redone with other costs
    python experiments/small_data/pool_choice.py compare R0 R1 R2

`compare` prints, per run, the CSF std of the pool, the targets and the chosen clones and the C std of the pool against
the parents', then the
signed mean / std errors (%) of the features of the clones chosen with each cost, averaged over the runs and
over choice seeds 0 and 1 (the unsigned std error in brackets), and C's std error per run. The measurements are
cached beside pool.npz.
"""
import os
import sys

import numpy as np
import pandas as pd

FEATURES = ["A", "V", "CSF", "Dn", "Ds", "Dns", "phi", "C"]
# the costs tried: weights on the descriptors (L_s/L_i, L_i/L_l, phi, log V), a Mahalanobis distance, phi left out,
# another kernel jitter; a 3-D roughness descriptor matched beside them (`hull`: the mesh's solidity
# V / V_hull, and A_hull / A), weighted as the others (1), twice or half; and a feature itself (`feature`)
COSTS = {
    "as committed": {},
    "aspects x2": dict(w=[2, 2, 1, 1]),
    "aspects x1.5": dict(w=[1.5, 1.5, 1, 1]),
    "phi x0.5": dict(w=[1, 1, 0.5, 1]),
    "mahalanobis": dict(maha=True),
    "no phi": dict(cols=[0, 1, 3]),
    "jitter 0.3": dict(jitter=0.3),
    "+ solidity": dict(hull=[0]),
    "+ solidity x2": dict(hull=[0], w=[1, 1, 1, 1, 2]),
    "+ solidity x0.5": dict(hull=[0], w=[1, 1, 1, 1, 0.5]),
    "+ solidity, hull area": dict(hull=[0, 1]),
    # C itself matched: a bound on what the pool holds, not a choice (the evaluate stage's C would restate it)
    "+ C itself (bound)": dict(feature=["C"]),
}


def capture(run_dir: str, overrides: list[str]) -> None:
    import mbgen.stages.generate as stage
    from mbgen.cli import main

    chooser = stage.select_matched

    def saving(desc, parent_desc, count, seed, **kw):
        for cache in ("pool_measured.npz", "pool_hull.npz"):  # measured from an earlier pool
            if os.path.exists(os.path.join(run_dir, cache)):
                os.remove(os.path.join(run_dir, cache))
        np.savez(os.path.join(run_dir, "pool.npz"), desc=np.asarray(desc), parent_desc=np.asarray(parent_desc))
        return chooser(desc, parent_desc, count, seed, **kw)

    stage.select_matched = saving
    sys.argv[1:] = overrides
    main()


def hull_measures(desc) -> np.ndarray:
    """(V / V_hull, A_hull / A) of each avatar's mesh (the evaluate stage's, resolution 48), shape (N, 2);
    NaN where it cannot be meshed. The convex hull by scipy's Qhull."""
    from scipy.spatial import ConvexHull, QhullError

    from mbgen.features import _Avatar, _as_surface

    out = np.full((len(desc), 2), np.nan)
    for i, d in enumerate(np.asarray(desc, np.float64)):
        try:
            surface = _as_surface(_Avatar(d[:, 0], d[:, 1:]), f"particle {i}")
            hull = ConvexHull(surface.vertices)
        except (ValueError, QhullError):  # nothing to mesh, or a mesh too flat for a hull
            continue
        out[i] = surface.volume / hull.volume, hull.area / surface.area
    return out


def hulls(run_dir: str):
    """`hull_measures` of the pool and of the parents, cached beside pool.npz."""
    cache = os.path.join(run_dir, "pool_hull.npz")
    if not os.path.exists(cache):
        f = np.load(os.path.join(run_dir, "pool.npz"))
        np.savez(cache, h=hull_measures(f["desc"]), hp=hull_measures(f["parent_desc"]))
    c = np.load(cache)
    return c["h"], c["hp"]


def measured(run_dir: str):
    """(pool descriptors, parents' descriptors, pool features, parents' features), cached in run_dir."""
    from mbgen.features import shape_features_many
    from mbgen.generate import selection_descriptors
    from mbgen.metaball import Metaball

    cache = os.path.join(run_dir, "pool_measured.npz")
    if not os.path.exists(cache):
        f = np.load(os.path.join(run_dir, "pool.npz"))
        tables = {}
        for name in ("desc", "parent_desc"):
            d = f[name].astype(np.float64)
            tables[name] = shape_features_many(Metaball(k=d[..., 0], centers=d[..., 1:]), workers=2, errors="nan")[FEATURES]
        np.savez(cache, s=selection_descriptors(f["desc"], workers=2), sp=selection_descriptors(f["parent_desc"]),
                 pool=tables["desc"].to_numpy(), parents=tables["parent_desc"].to_numpy())
    c = np.load(cache)
    return c["s"], c["sp"], pd.DataFrame(c["pool"], columns=FEATURES), pd.DataFrame(c["parents"], columns=FEATURES)


def choose(s, sp, count: int, seed: int, *, jitter=0.5, w=None, maha=False, cols=None) -> np.ndarray:
    """`mbgen.generate.match_descriptors` with another cost: weights `w`, a Mahalanobis distance, or `cols` only."""
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

    from mbgen.generate import descriptor_targets

    cols = list(range(s.shape[1])) if cols is None else cols
    s, sp = s[:, cols], sp[np.isfinite(sp).all(1)][:, cols]
    rows = np.flatnonzero(np.isfinite(s).all(1))
    t = descriptor_targets(sp, count, np.random.default_rng(seed), jitter=jitter)
    if maha:
        whiten = np.linalg.inv(np.linalg.cholesky(np.cov(sp, rowvar=False))).T
        a, b = t @ whiten, s[rows] @ whiten
    else:
        scale = sp.std(0) / (1.0 if w is None else np.asarray(w, float)[cols])
        a, b = t / scale, s[rows] / scale
    return rows[linear_sum_assignment(cdist(a, b, "sqeuclidean"))[1]]


def compare(run_dirs: list[str], count: int = 1000) -> None:
    from mbgen.generate import descriptor_targets

    def csf(d):  # L_s / sqrt(L_i L_l) from the two ratios
        return d[:, 0] * np.sqrt(d[:, 1])

    rows = {k: [] for k in COSTS}
    for r in run_dirs:
        s, sp, pool, parents = measured(r)
        ok = np.isfinite(s).all(1)
        ref = csf(sp).std(ddof=1)
        sets = {"pool": s[ok], "targets": descriptor_targets(sp, count, np.random.default_rng(0), jitter=0.5),
                "chosen": s[choose(s, sp, count, 0)]}
        print(r, "CSF std against the parents':",
              ", ".join(f"{k} {100 * (csf(v).std(ddof=1) / ref - 1):+.1f} %" for k, v in sets.items())
              + f"; the pool's C std {100 * (pool.C[ok].std() / parents.C.std() - 1):+.1f} %")
        h, hp = hulls(r)
        for name, kw in COSTS.items():
            kw = dict(kw)
            cols, named = kw.pop("hull", []), kw.pop("feature", [])
            s_ = np.hstack([s, h[:, cols], pool[named].to_numpy()])
            sp_ = np.hstack([sp, hp[:, cols], parents[named].to_numpy()])
            e = []
            for seed in (0, 1):
                c = pool.iloc[choose(s_, sp_, count, seed, **kw)]
                e.append({f: (100 * (c[f].mean() / parents[f].mean() - 1), 100 * (c[f].std() / parents[f].std() - 1))
                          for f in FEATURES})
            rows[name].append({f: np.mean([x[f] for x in e], axis=0) for f in FEATURES})
    print("| cost | " + " | ".join(FEATURES) + " |")
    print("|---|" + "---|" * len(FEATURES))
    for name, rr in rows.items():
        cells = [f"{np.mean([r[f][0] for r in rr]):+.1f} / {np.mean([r[f][1] for r in rr]):+.1f} "
                 f"({np.mean([abs(r[f][1]) for r in rr]):.1f})" for f in FEATURES]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("C's signed std error (%) per run:")
    for name, rr in rows.items():
        print(f"  {name}: " + " ".join(f"{r['C'][1]:+.1f}" for r in rr))


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "capture":
        capture(sys.argv[2], sys.argv[3:])
    elif len(sys.argv) > 2 and sys.argv[1] == "compare":
        compare(sys.argv[2:])
    else:
        sys.exit(__doc__)
