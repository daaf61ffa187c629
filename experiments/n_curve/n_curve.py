"""Fit quality and cost against the number of control points n, through the stage's own fit.

    python experiments/n_curve/n_curve.py RUN/segment/grains.npz OUT.csv [--n 20,40,80,160] [--seed 0]

GRAINS is a segment stage's grains.npz (e.g. from `mbgen data=cobble_20 'stages=[segment]'`).
Every grain is fitted at each n with the default serializer (`mbgen.serialize.fit.fit_grains`,
batches of serializer.batch grains), and one row per (n, grain) is written with the fit report
(IoU and every feature's error against the true solid where there is one, the cloud distance
otherwise) and seconds per grain (hull + fit, without the report; the first batch of each n
includes its compile). Prints the medians per n.
"""

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from mbgen.io.grains import GrainSet
from mbgen.serialize.fit import fit_grains, serializer_config

KEYS = ("iou", "vol_err", "area_err", "err_phi", "err_C", "err_Dns", "cloud_dist_mean", "cloud_dist_p95", "active", "seconds")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("grains")
    ap.add_argument("out")
    ap.add_argument("--n", default="20,40,80,160")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    grains = GrainSet.load(args.grains).grains
    rows = []
    for n in (int(x) for x in args.n.split(",")):
        cfg = serializer_config("default", {"n": n})
        t0 = time.perf_counter()
        for i in range(0, len(grains), int(cfg.batch)):
            for r in fit_grains(grains[i : i + int(cfg.batch)], cfg, seed=args.seed):
                rows.append({"n": n, "name": r["name"], **{k: r["metrics"].get(k, np.nan) for k in KEYS}})
        wall = time.perf_counter() - t0
        sel = [r for r in rows if r["n"] == n]

        def med(key, absolute=False):
            v = np.array([r[key] for r in sel], float)
            v = v[np.isfinite(v)]
            return np.median(np.abs(v) if absolute else v) if len(v) else np.nan

        print(f"n={n}: {len(sel)} grains, median IoU {med('iou'):.4f}, |phi err| {100 * med('err_phi', True):.2f} %, "
              f"|A err| {100 * med('area_err', True):.2f} %, |V err| {100 * med('vol_err', True):.2f} %, "
              f"cloud p95 {100 * med('cloud_dist_p95'):.2f} % D_eq, s/grain median {med('seconds'):.2f} "
              f"(wall {wall / len(sel):.2f} incl. report)", flush=True)
        out = Path(args.out)
        with open(out.with_suffix(".tmp"), "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=["n", "name", *KEYS])
            wr.writeheader()
            wr.writerows(rows)
        out.with_suffix(".tmp").replace(out)


if __name__ == "__main__":
    main()
