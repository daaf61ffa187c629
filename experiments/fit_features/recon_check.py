"""Is the cloud reconstruction of the fit report trustworthy? Check it where the truth is known.

    python experiments/fit_features/recon_check.py GRAINS.npz [--csv OUT] [--hull]

GRAINS is a segment stage's grains.npz of `data=cobble_20`. For each of the 8 stones with a closed
mesh, the stone's own scanned cloud is reconstructed exactly as the fit report does for grains with
no true solid (`mbgen.serialize.recon.reconstruct_cloud`, conf/serializer/default.yaml's
metrics.reconstruct_* settings) and its area, volume and sphericity are compared with the mesh's
outer shell (`mbgen.shape_features`, relative error = reconstruction / mesh − 1). `--hull`
reconstructs from the serializer's farthest-point subsample (m points) instead of the whole cloud.
Needs pymeshlab (`pip install 'mbgen[recon]'`).
"""

import argparse
import csv
import time

import numpy as np

from mbgen.features import shape_features
from mbgen.io.grains import GrainSet
from mbgen.serialize.fit import hull_from_config, serializer_config
from mbgen.serialize.init import outward_normals
from mbgen.serialize.recon import reconstruct_cloud, unsupported_share


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("grains")
    ap.add_argument("--csv", default=None)
    ap.add_argument("--hull", action="store_true")
    args = ap.parse_args()
    cfg = serializer_config("default", {})
    mcfg = cfg.metrics
    rows = []
    for g in GrainSet.load(args.grains).grains:
        if g.mesh is None:
            continue
        p, n = g.points, g.normals
        if args.hull:
            h = hull_from_config(g.points, cfg, normals=g.normals, seed=0, name=g.name)
            p, n = h.from_frame(h.points), outward_normals(h)
        t0 = time.perf_counter()
        row = {"name": g.name, "points": len(p)}
        try:
            rec = reconstruct_cloud(p, n, depth=int(mcfg.reconstruct_depth), box=float(mcfg.reconstruct_box), name=g.name)
            row["seconds"] = time.perf_counter() - t0
            fr, ft = shape_features(rec), shape_features(g.mesh)
            row.update({f"err_{k}": fr[k] / ft[k] - 1.0 for k in ("A", "V", "phi")})
            row["recon_gap"] = unsupported_share(rec, p, spacings=float(mcfg.reconstruct_gap))
            row["truth_gap"] = unsupported_share(g.mesh, p, spacings=float(mcfg.reconstruct_gap))
        except ValueError as e:
            row.update(seconds=time.perf_counter() - t0, error=str(e))
        rows.append(row)
        print(row, flush=True)
    print("| stone | points | A err | V err | φ err | recon gap | truth-mesh gap | s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['name']} | {r['points']} | failed: {r['error']} | | | | | {r['seconds']:.1f} |")
        else:
            print(f"| {r['name']} | {r['points']} | {100*r['err_A']:+.2f} % | {100*r['err_V']:+.2f} % | {100*r['err_phi']:+.2f} % "
                  f"| {100*r['recon_gap']:.2f} % | {100*r['truth_gap']:.2f} % | {r['seconds']:.1f} |")
    ok = [r for r in rows if "error" not in r]
    if ok:
        print(f"median |A err| {100*np.median([abs(r['err_A']) for r in ok]):.2f} %, |V err| "
              f"{100*np.median([abs(r['err_V']) for r in ok]):.2f} %, |phi err| {100*np.median([abs(r['err_phi']) for r in ok]):.2f} %, "
              f"worst phi {100*max(abs(r['err_phi']) for r in ok):.2f} %; {len(rows) - len(ok)} failed")
    if args.csv:
        keys = ["name", "points", "err_A", "err_V", "err_phi", "recon_gap", "truth_gap", "seconds", "error"]
        with open(args.csv, "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=keys)
            wr.writeheader()
            wr.writerows(rows)


if __name__ == "__main__":
    main()
