"""Serializers side by side from the serialize stage's own fit reports: IoU and every feature's error.

    python feature_table.py 'ours (default)=RUN_A,RUN_B' 'ga_paper=RUN_C,RUN_D' ... [--copy DIR]

Each column is a label and one or more run folders of
`mbgen 'stages=[segment,serialize]' data=... serializer=... serializer.seed=S run_dir=RUN` (one per
seed). Only the grains with a true solid (finite IoU in `serialize/fit_report.csv`) count. Per run:
median IoU, median |err_X| of each feature (avatar / true solid - 1), worst |err_phi|, the signed
medians of err_A and err_phi, and the stage's seconds per grain (`serialize/DONE.json`: the fits'
wall time over the grains fitted, JIT compiles included, the fit report not). Each cell is the
mean over the column's runs, ± the sd (ddof 1) where there are two or more. `--copy DIR` copies
each run's fit_report.csv there as <run folder's name>.csv.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path

import numpy as np

from mbgen.features import FEATURES

LABELS = {"A": "A", "V": "V", "CSF": "CSF", "Dn": "D_n", "Ds": "D_s", "Dns": "D_ns", "phi": "φ", "C": "C"}


def run_stats(run: Path) -> dict[str, float]:
    """The medians of one run's fit report over its grains with a true solid."""
    report = run / "serialize" / "fit_report.csv"
    done = run / "serialize" / "DONE.json"
    for f in (report, done):
        if not f.is_file():
            raise FileNotFoundError(f"{f}: not found; is {run} a finished serialize run?")
    with open(report, newline="") as fh:
        rows = list(csv.DictReader(fh))
    missing = [k for k in ("iou", *(f"err_{f}" for f in FEATURES)) if rows and k not in rows[0]]
    if missing:
        raise KeyError(f"{report}: no column {', '.join(missing)} (a fit report older than the feature errors?)")
    rows = [r for r in rows if np.isfinite(float(r["iou"]))]
    if not rows:
        raise ValueError(f"{report}: no grain with a true solid (every IoU is NaN)")

    def col(key):
        return np.array([float(r[key]) for r in rows])

    out = {"grains": float(len(rows)), "iou": float(np.median(col("iou")))}
    for f in FEATURES:
        out[f] = 100 * float(np.nanmedian(np.abs(col(f"err_{f}"))))
    out["worst_phi"] = 100 * float(np.nanmax(np.abs(col("err_phi"))))
    out["signed_A"] = 100 * float(np.nanmedian(col("err_A")))
    out["signed_phi"] = 100 * float(np.nanmedian(col("err_phi")))
    summary = json.loads(done.read_text())
    summary = summary.get("metrics", summary)
    out["seconds"] = float(summary["seconds_per_grain"])
    return out


def cell(values: list[float], digits: int) -> str:
    v = np.asarray(values)
    text = f"{v.mean():.{digits}f}"
    return text + (f" ± {v.std(ddof=1):.{digits}f}" if len(v) > 1 else "")


def copy_reports(run: Path, dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "serialize" / "fit_report.csv", dest / f"{run.name}.csv")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("columns", nargs="+", help="LABEL=RUN[,RUN...]")
    ap.add_argument("--copy", default=None, help="copy every run's fit_report.csv into this folder")
    a = ap.parse_args()
    cols = []
    for arg in a.columns:
        label, _, runs = arg.partition("=")
        if not runs:
            raise SystemExit(f"column '{arg}': expected LABEL=RUN[,RUN...]")
        paths = [Path(p) for p in runs.split(",")]
        cols.append((label, [run_stats(p) for p in paths]))
        if a.copy:
            for p in paths:
                copy_reports(p, Path(a.copy))
    seeds = "/".join(str(len(s)) for _, s in cols)
    print(f"| ({seeds} seeds; grains with a true solid: {'/'.join(str(int(s[0]['grains'])) for _, s in cols)}) | "
          + " | ".join(label for label, _ in cols) + " |")
    print("|---|" + "---|" * len(cols))
    lines = [("median IoU", "iou", 4)] + [(f"median abs. {LABELS.get(f, f)} error, %", f, 2) for f in FEATURES]
    lines += [("worst abs. φ error, %", "worst_phi", 2), ("median A error (signed), %", "signed_A", 2),
              ("median φ error (signed), %", "signed_phi", 2), ("s per grain (stage, compiles incl.)", "seconds", 2)]
    for title, key, digits in lines:
        print(f"| {title} | " + " | ".join(cell([s[key] for s in stats], digits) for _, stats in cols) + " |")


if __name__ == "__main__":
    main()
