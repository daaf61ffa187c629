"""Mean ± sd over seeds of `measure.py` outputs: one markdown row per group of JSON files.

    python experiments/small_data/summary.py LABEL=a.json,b.json,c.json [LABEL=...]

When every result holds feature errors (`measure.py --features K`), a second table follows:
per feature the mean ± sd over seeds of the clones' mean error / std error (%), and the range
of the KS p-values.
"""

from __future__ import annotations

import json
import sys

import numpy as np

COLUMNS = (("active_units", "active units / 128", 1, "{:.0f}"), ("kl_per_grain", "KL per grain (nats)", 1, "{:.2f}"),
           ("copies_of_drawn", "copies % of draws", 100, "{:.1f}"), ("pieces_of_drawn", "pieces % of draws", 100, "{:.1f}"),
           ("rejected_of_drawn", "rejected % of draws", 100, "{:.1f}"))


def row(label: str, results: list[dict]) -> str:
    cells = [label, str(len(results))]
    for key, _, scale, fmt in COLUMNS:
        v = scale * np.array([r[key] for r in results], dtype=float)
        cells.append(fmt.format(v.mean()) + (" ± " + fmt.format(v.std(ddof=1)) if len(v) > 1 else ""))
    cells.append(f"{sum(r['collapse'] for r in results)} of {len(results)}")
    return "| " + " | ".join(cells) + " |"


def main(argv=None):
    args = sys.argv[1:] if argv is None else argv
    print("| model | seeds | " + " | ".join(c[1] for c in COLUMNS) + " | collapse flag |")
    print("|---" * (len(COLUMNS) + 3) + "|")
    groups = []
    for arg in args:
        label, files = arg.split("=", 1)
        results = [r for f in files.split(",") for r in json.load(open(f))]
        groups.append((label, results))
        print(row(label, results))
    if groups and all("features" in r for _, results in groups for r in results):
        print()
        print(feature_table(groups))


def feature_table(groups) -> str:
    """Per group, per feature: mean ± sd over seeds of the mean / std errors (%) and the KS p range."""
    names = list(groups[0][1][0]["features"]["errors"])
    lines = ["| model | seeds | " + " | ".join(names) + " |", "|---" * (len(names) + 2) + "|"]
    for label, results in groups:
        cells = [label, str(len(results))]
        for name in names:
            e = [r["features"]["errors"][name] for r in results]
            part = []
            for key in ("mean", "std"):
                v = np.array([x[key] for x in e], dtype=float)
                part.append(f"{v.mean():+.1f}" + (f" ± {v.std(ddof=1):.1f}" if len(v) > 1 else ""))
            p = [x["ks_p"] for x in e]
            cells.append(f"{part[0]} / {part[1]} / p {min(p):.2g}–{max(p):.2g}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
