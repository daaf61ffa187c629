"""Tables of oracle.py's runs: per stone (mean over the seeds given) and the medians' mean ± sd over seeds.

    python experiments/fit_angular/oracle_table.py DIR NAME=PREFIX [NAME=PREFIX ...] [--seeds 0,1]

Each PREFIX names DIR/PREFIX_s<seed>.csv (oracle.py's output, quick.py's columns), e.g.
"(a) stage=stage_default" "(b) oracle n=40=oracle_sharp_n40".
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

COLS = [("iou", "IoU", 1, False), ("err_phi", "φ err (%)", 100, False), ("err_A", "A err (%)", 100, False),
        ("err_V", "V err (%)", 100, False), ("err_C", "C err (%)", 100, False)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--seeds", default="0,1")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    runs = [r.rsplit("=", 1) for r in a.runs]
    data = {name: [pd.read_csv(Path(a.dir) / f"{pre}_s{s}.csv", dtype={"name": str}) for s in seeds] for name, pre in runs}
    print(f"Medians over the 8 stones, mean ± sd over seeds {a.seeds}:\n")
    print("| fit | median IoU | median abs. φ err | worst abs. φ err | median abs. A err | median abs. V err | median abs. C err |")
    print("|---|---|---|---|---|---|---|")
    for name, dfs in data.items():
        vals = [[d["iou"].median(), 100 * d["err_phi"].abs().median(), 100 * d["err_phi"].abs().max(),
                 100 * d["err_A"].abs().median(), 100 * d["err_V"].abs().median(), 100 * d["err_C"].abs().median()]
                for d in dfs]
        v = np.array(vals)
        sd = v.std(axis=0, ddof=1) if len(v) > 1 else np.full(v.shape[1], np.nan)
        cells = [f"{m:.4f} ± {s:.4f}" if j == 0 else f"{m:.2f} ± {s:.2f} %" for j, (m, s) in enumerate(zip(v.mean(0), sd))]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print(f"\nPer stone, mean over seeds {a.seeds} (IoU; φ, A, V, C errors in %):\n")
    names = list(data)
    print("Each cell: " + " → ".join(names) + ".\n")
    print("| stone | " + " | ".join(lab for _, lab, _, _ in COLS) + " |")
    print("|---" * (1 + len(COLS)) + "|")
    stones = data[names[0]][0]["name"].tolist()
    for st in stones:
        cells = []
        for key, _, mul, _ in COLS:
            per = [np.mean([float(d.loc[d["name"] == st, key].iloc[0]) for d in data[n]]) * mul for n in names]
            cells.append(" → ".join(f"{x:.3f}" if key == "iou" else f"{x:+.1f}" for x in per))
        print(f"| {st} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
