"""Print the figures a caption or a reading quotes from finished paper_datasets run folders.

    python experiments/paper_datasets/run_figures.py outputs/cobble_20_s0 [outputs/cobble_20_s1 ...]

Per run: clones kept of drawn and the rejections by reason (generate/DONE.json), the signed
errors of each feature's mean and std (clones vs parents, std with ddof = 1, from
evaluate/features_{parents,clones}.csv; their absolute values are the report's mean_err /
std_err), the KS p-value (headline.json), the prior check's verdict line, and the parents' and
clones' phi std with and without the grain whose avatar fits worst (serialize/fit_report.csv,
largest rms). Reads files only; writes nothing.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd

FEATURES = ["A", "V", "CSF", "Dn", "Ds", "Dns", "phi", "C"]


def run_figures(run: Path) -> str:
    gen = json.loads((run / "generate" / "DONE.json").read_text())["metrics"]
    head = json.loads((run / "headline.json").read_text())["metrics"]
    par = pd.read_csv(run / "evaluate" / "features_parents.csv")
    clo = pd.read_csv(run / "evaluate" / "features_clones.csv")
    fit = pd.read_csv(run / "serialize" / "fit_report.csv")
    verdict_md = run / "prior_check" / "verdict.md"
    verdict = verdict_md.read_text().splitlines()[0] if verdict_md.exists() else "prior check: not run in this folder"
    out = [f"== {run}",
           f"kept {gen['clones']:.0f} of {gen['sampled']:.0f} drawn (acceptance {gen['acceptance_rate']:.3f}); "
           f"rejected pieces {gen['rejected_pieces']:.0f}, copies {gen['rejected_copies']:.0f}, "
           f"empty {gen['rejected_empty']:.0f}",
           "feature | mean err % (signed) | std err % (signed) | KS p | W1/sd"]
    for f in FEATURES:
        pm, cm = par[f].mean(), clo[f].mean()
        ps, cs = par[f].std(ddof=1), clo[f].std(ddof=1)
        out.append(f"{f} | {100 * (cm - pm) / pm:+.2f} | {100 * (cs - ps) / ps:+.2f} | "
                   f"{head[f'evaluate/{f}/ks_p']:.3g} | {head[f'evaluate/{f}/w1']:.3f}")
    worst = fit.loc[fit["rms"].idxmax()]
    name = str(worst["name"])
    rest = par[par["name"].astype(str) != name]
    row = par[par["name"].astype(str) == name]
    out.append(f"worst fit (largest rms): {name}: rms {worst['rms']:.3g}, dist_mean {worst['dist_mean']:.3g}, "
               f"cloud_dist_p95 {worst['cloud_dist_p95']:.3g}; its avatar phi {row['phi'].iloc[0]:.3f}, "
               f"C {row['C'].iloc[0]:.3f}")
    out.append(f"phi std: parents {par['phi'].std(ddof=1):.4f} (without {name}: {rest['phi'].std(ddof=1):.4f}), "
               f"clones {clo['phi'].std(ddof=1):.4f}")
    out.append(f"prior check: {verdict}")
    return "\n".join(out)


def main(argv: list[str]) -> None:
    if not argv:
        raise SystemExit(__doc__)
    for a in argv:
        run = Path(a)
        if not (run / "generate" / "DONE.json").is_file():
            raise SystemExit(f"{run}: no generate/DONE.json (not a finished run folder)")
        print(run_figures(run))


if __name__ == "__main__":
    main(sys.argv[1:])
