"""Fit a few named grains over several serializer seeds and print the fit report's cloud columns.

    python experiments/fit_angular/one_grain.py GRAINS.npz NAME[,NAME...] SEED[,SEED...] ['{"json": "overrides"}']

For grains with no true solid (only a cloud), where the fit report has no IoU: rms (of f - 1 over
the hull), the cloud's 95th-percentile distance to the avatar surface over D_eq, and the normal
agreement |cos|, each grain fitted by the stage's own fit (`mbgen.serialize.fit.fit_grains`).
"""

import json
import sys

from mbgen.io.grains import GrainSet
from mbgen.serialize.fit import fit_grains, serializer_config

KEYS = ("rms", "cloud_dist_p95", "normal_cos", "iou", "err_phi", "active")


def main():
    grains = GrainSet.load(sys.argv[1]).grains
    names = sys.argv[2].split(",")
    seeds = [int(s) for s in sys.argv[3].split(",")]
    cfg = serializer_config("default", json.loads(sys.argv[4]) if len(sys.argv) > 4 else {})
    chosen = [g for g in grains if g.name in names]
    print("| seed | grain | " + " | ".join(KEYS) + " |")
    print("|---" * (len(KEYS) + 2) + "|")
    for s in seeds:
        for r in fit_grains(chosen, cfg, seed=s):
            m = r["metrics"]
            print(f"| {s} | {r['name']} | " + " | ".join(f"{float(m.get(k, float('nan'))):.3f}" for k in KEYS) + " |", flush=True)


if __name__ == "__main__":
    main()
