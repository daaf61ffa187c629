"""Quick loop of issue #18: fit only the stones that have a true solid, print IoU and feature errors.

    python experiments/fit_angular/quick.py GRAINS.npz CONFIG ['{"json": "overrides"}'] [--seed 0] [--csv OUT]

GRAINS is a segment stage's grains.npz (`mbgen data=cobble_20 'stages=[segment]'`). The grains with
a true solid are fitted in one batch by the stage's own fit (`mbgen.serialize.fit.fit_grains`) with
conf/serializer/CONFIG.yaml plus the overrides; the report is the stage's (`fit_report.csv` columns).
"""

import argparse
import csv
import json
import time

import numpy as np

from mbgen.io.grains import GrainSet
from mbgen.serialize.fit import fit_grains, serializer_config

KEYS = ("iou", "err_A", "err_V", "err_phi", "err_C", "area_err", "vol_err", "cloud_dist_p95", "normal_cos", "active", "seconds")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("grains")
    ap.add_argument("config")
    ap.add_argument("overrides", nargs="?", default="{}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--csv", default=None)
    ap.add_argument("--all", action="store_true", help="every grain, not only those with a true solid")
    ap.add_argument("--save", default=None, help="write the avatars (input units) to this .npz")
    args = ap.parse_args()
    grains = [g for g in GrainSet.load(args.grains).grains if args.all or g.mesh is not None]
    cfg = serializer_config(args.config, json.loads(args.overrides))
    t0 = time.perf_counter()
    rows, saved = [], {}
    for i in range(0, len(grains), int(cfg.batch)):
        for r in fit_grains(grains[i: i + int(cfg.batch)], cfg, seed=args.seed):
            rows.append({"name": r["name"], **{k: r["metrics"].get(k, np.nan) for k in KEYS}})
            saved[f"k_{r['name']}"] = np.asarray(r["k"]) * r["scale"] ** 2
            saved[f"c_{r['name']}"] = np.asarray(r["centers"]) * r["scale"] + r["translation"]
    if args.save:
        np.savez(args.save, **saved)
    wall = time.perf_counter() - t0
    print(f"# {args.config} {args.overrides} seed {args.seed}: {len(rows)} grains, wall {wall:.0f} s")
    print("| stone | IoU | A err | V err | phi err | C err | s |")
    for r in rows:
        print(f"| {r['name']} | {r['iou']:.3f} | {100*r['err_A']:+.1f} | {100*r['err_V']:+.1f} | {100*r['err_phi']:+.1f} "
              f"| {100*r['err_C']:+.1f} | {r['seconds']:.1f} |")

    def med(k, a=False):
        v = np.array([r[k] for r in rows], float)
        v = v[np.isfinite(v)]
        return np.median(np.abs(v) if a else v) if len(v) else np.nan

    phi = np.array([r["err_phi"] for r in rows], float)
    print(f"SUMMARY IoU {med('iou'):.4f} |A| {100*med('err_A', True):.2f} |V| {100*med('err_V', True):.2f} "
          f"|phi| {100*med('err_phi', True):.2f} worst phi {100*np.nanmax(np.abs(phi)):.2f} A {100*med('err_A'):+.2f} "
          f"phi {100*med('err_phi'):+.2f} p95 {100*med('cloud_dist_p95'):.2f} s/grain {med('seconds'):.2f}", flush=True)
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=["name", *KEYS])
            wr.writeheader()
            wr.writerows(rows)


if __name__ == "__main__":
    main()
