"""The clones of a small set against the population its parents were drawn from, beside the parents themselves.

The Ottawa-like sets are nested (ottawa_10 = the first 10 grains of ottawa_100 = the first 100 of ottawa_290), so
ottawa_290's grains 100-289 are grains of the same population that neither smaller set saw. Their features
(evaluate/features_parents.csv of an ottawa_290 run, the evaluate stage's settings) are the reference; each
run's parents (its own data seed's grains; the script refuses a run whose parents include a reference grain)
and its delivered clones (evaluate/features_clones.csv) are compared with it: signed error of the mean and of
the std (%), and the two-sample KS p.

    python experiments/small_data/population_fidelity.py RUN_290 ottawa_10=R0,R1,R2 ottawa_100=R0,R1,R2
"""
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

FEATURES = ["A", "V", "CSF", "Dn", "Ds", "Dns", "phi", "C"]


def errors(x: pd.DataFrame, ref: pd.DataFrame) -> dict[str, tuple[float, float, float]]:
    out = {}
    for f in FEATURES:
        a, r = x[f].dropna().to_numpy(), ref[f].dropna().to_numpy()
        out[f] = (100 * (a.mean() / r.mean() - 1), 100 * (a.std(ddof=1) / r.std(ddof=1) - 1), stats.ks_2samp(a, r).pvalue)
    return out


def cell(values) -> str:
    v = np.array(values)
    if len(v) == 1:
        return f"{v[0, 0]:+.1f} / {v[0, 1]:+.1f} / p {v[0, 2]:.2g}"
    return (f"{v[:, 0].mean():+.1f} ± {v[:, 0].std(ddof=1):.1f} / {v[:, 1].mean():+.1f} ± {v[:, 1].std(ddof=1):.1f}"
            f" / p {v[:, 2].min():.2g}–{v[:, 2].max():.2g}")


def main() -> None:
    big = pd.read_csv(Path(sys.argv[1]) / "evaluate" / "features_parents.csv")
    ref = big.iloc[100:]
    print(f"reference: {len(ref)} grains ({ref['name'].iloc[0]} .. {ref['name'].iloc[-1]}); cells: mean err / std err / KS p "
          "(runs: mean ± sd, p range)\n")
    print("| set | against the population | n | " + " | ".join(FEATURES) + " |")
    print("|---|---|---|" + "---|" * len(FEATURES))
    held = {tuple(np.round(row, 9)) for row in ref[FEATURES].to_numpy()}
    for spec in sys.argv[2:]:
        name, runs = spec.split("=", 1)
        runs = runs.split(",")
        # each run's own parents (a run of another seed draws other grains of the population)
        parents = [pd.read_csv(Path(r) / "evaluate" / "features_parents.csv") for r in runs]
        for r, p in zip(runs, parents):
            if any(tuple(np.round(row, 9)) in held for row in p[FEATURES].to_numpy()):
                raise SystemExit(f"{r}: a parent is one of the reference grains")
        per_parents = [errors(p, ref) for p in parents]
        per_run = [errors(pd.read_csv(Path(r) / "evaluate" / "features_clones.csv"), ref) for r in runs]
        print(f"| {name} | the parents, {len(runs)} runs | {len(parents[0])} each | "
              + " | ".join(cell([e[f] for e in per_parents]) for f in FEATURES) + " |")
        print(f"| {name} | their clones, {len(runs)} runs | 1000 each | "
              + " | ".join(cell([e[f] for e in per_run]) for f in FEATURES) + " |")


if __name__ == "__main__":
    main()
