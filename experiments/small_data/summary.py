"""Mean ± sd over seeds of `measure.py` outputs: one markdown row per group of JSON files.

    python experiments/small_data/summary.py LABEL=a.json,b.json,c.json [LABEL=...]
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
    for arg in args:
        label, files = arg.split("=", 1)
        results = [r for f in files.split(",") for r in json.load(open(f))]
        print(row(label, results))


if __name__ == "__main__":
    main()
