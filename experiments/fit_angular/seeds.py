"""Mean ± sd over seeds of quick.py's medians, one row per variant.

    python experiments/fit_angular/seeds.py NAME=RUN_s0.csv,RUN_s1.csv [NAME=...]

Each CSV is a `quick.py --csv` output (one row per stone). Per CSV: median IoU, median |φ err|,
worst |φ err|, median |A err|, median |V err|, median seconds per grain; then mean ± sd (ddof=1).
"""

import sys

import numpy as np
import pandas as pd


def stats(path):
    d = pd.read_csv(path)
    return {"IoU": d["iou"].median(), "|φ|": 100 * d["err_phi"].abs().median(), "worst φ": 100 * d["err_phi"].abs().max(),
            "|A|": 100 * d["err_A"].abs().median(), "|V|": 100 * d["err_V"].abs().median(), "s/grain": d["seconds"].median()}


def main():
    keys = ["IoU", "|φ|", "worst φ", "|A|", "|V|", "s/grain"]
    print("| variant | seeds | median IoU | abs. φ err | worst φ err | abs. A err | abs. V err | s/grain |")
    print("|---|---|---|---|---|---|---|---|")
    for arg in sys.argv[1:]:
        name, files = arg.split("=", 1)
        rows = [stats(f) for f in files.split(",")]
        cells = []
        for k in keys:
            v = np.array([r[k] for r in rows])
            sd = v.std(ddof=1) if len(v) > 1 else float("nan")
            cells.append(f"{v.mean():.4f} ± {sd:.4f}" if k == "IoU" else f"{v.mean():.2f} ± {sd:.2f}")
        print(f"| {name} | {len(rows)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
