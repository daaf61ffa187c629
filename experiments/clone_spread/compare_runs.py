"""Clones against parents, run against run: signed errors and KS over seeds, from finished run folders.

    python experiments/clone_spread/compare_runs.py LABEL=RUN[,RUN...] [LABEL=RUN,...] [--md] [--paper=DATA]

Each RUN is a run folder whose evaluate stage finished (evaluate/comparison.csv) and whose
generate stage wrote generate/DONE.json. For each label (one setting, its runs one per seed) it
prints, per feature, the signed relative error of the clones' mean and std against the parents'
(%), the KS p-value, as mean ± sd over the runs, how many runs KS rejects at p < 0.05, and the
acceptance rate of generation (--md: one Markdown row per label, each feature's cell "mean error /
std error"; --paper=DATA, e.g. ottawa_100: a last column counting the paper's Appendix-B cells of
that data set, `mbgen.report.PAPER_APPENDIX_B`, where the mean over the runs of |error| is lower). Signed, unlike the evaluate stage's |errors|: "rounder" and
"narrower" are what the runs are read for.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

FEATURES = ["A", "V", "CSF", "Dn", "Ds", "Dns", "phi", "C"]


def signed(run: Path) -> pd.DataFrame:
    table = run / "evaluate" / "comparison.csv"
    if not table.exists():
        raise SystemExit(f"{table}: missing; the run's evaluate stage has not finished")
    c = pd.read_csv(table)
    c = c[c.generator == "clones"].set_index("feature").loc[FEATURES]
    return pd.DataFrame({"mean": 100 * (c["mean"] / c.parent_mean - 1), "std": 100 * (c["std"] / c.parent_std - 1),
                         "ks_p": c.ks_p})


def acceptance(run: Path) -> float:
    done = run / "generate" / "DONE.json"
    if not done.exists():
        raise SystemExit(f"{done}: missing; the run's generate stage has not finished")
    return float(json.loads(done.read_text())["metrics"]["acceptance_rate"])


def pm(values, digits=1) -> str:
    v = np.asarray(values, dtype=float)
    return f"{v.mean():+.{digits}f} ± {v.std(ddof=1):.{digits}f}" if len(v) > 1 else f"{v[0]:+.{digits}f}"


def main(argv):
    md = "--md" in argv
    paper = next((a.split("=", 1)[1] for a in argv if a.startswith("--paper=")), None)
    groups = [a.split("=", 1) for a in argv if not a.startswith("--")]
    if not groups or any(len(g) != 2 for g in groups):
        raise SystemExit(__doc__)
    rows, wide = [], []
    for label, runs in groups:
        runs = [Path(r) for r in runs.split(",")]
        tables = [signed(r) for r in runs]
        acc = [acceptance(r) for r in runs]
        for f in FEATURES:
            mean = [t.loc[f, "mean"] for t in tables]
            std = [t.loc[f, "std"] for t in tables]
            p = [t.loc[f, "ks_p"] for t in tables]
            rows.append({"setting": label, "runs": len(runs), "feature": f, "mean err %": pm(mean), "std err %": pm(std),
                         "KS p": " / ".join(f"{x:.2g}" for x in p), "KS rejects": f"{sum(x < 0.05 for x in p)} of {len(p)}",
                         "acceptance": " / ".join(f"{a:.3f}" for a in acc)})
        rejects = {f: sum(t.loc[f, "ks_p"] < 0.05 for t in tables) for f in FEATURES}
        beaten = ""
        if paper:
            from mbgen.report import DATA_ORDER, PAPER_APPENDIX_B

            cells = [(np.mean([abs(t.loc[f, col]) for t in tables]), PAPER_APPENDIX_B[f][i][DATA_ORDER.index(paper)])
                     for f in PAPER_APPENDIX_B for i, col in ((0, "mean"), (1, "std"))]
            beaten = f"{sum(ours < theirs for ours, theirs in cells)} of {len(cells)}"
        wide.append([label, str(len(runs))]
                    + [f"{pm([t.loc[f, 'mean'] for t in tables])} / {pm([t.loc[f, 'std'] for t in tables])}" for f in FEATURES]
                    + [", ".join(f"{f} {n}" for f, n in rejects.items() if n) or "none",
                       " / ".join(f"{a:.3f}" for a in acc)] + ([beaten] if paper else []))
    if md:
        # one row per setting: each feature's signed mean / std error (%, mean ± sd over the runs)
        head = ["setting", "runs", *FEATURES, "KS rejects (runs)", "acceptance"] + (["paper cells beaten"] if paper else [])
        print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
        for r in wide:
            print("| " + " | ".join(r) + " |")
    else:
        print(pd.DataFrame(rows).to_string(index=False))


if __name__ == "__main__":
    main(sys.argv[1:])
