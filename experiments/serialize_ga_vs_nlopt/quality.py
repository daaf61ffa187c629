"""Fit quality and speed of the default serializer: the 8 meshed real stones and synthetic blobs.

Writes quality.md beside this file. Usage (from the repo root):

    MBGEN_DATA=/path/to/shared/data python experiments/serialize_ga_vs_nlopt/quality.py [--config default]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from compare import blob
from mbgen.serialize.clouds import eesd_stones
from mbgen.serialize.fit import _to_input_frame, fit_hulls, hull_from_config, load_serializer_config
from mbgen.serialize.metrics import fit_metrics


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="default")
    ap.add_argument("--synthetic", type=int, default=8)
    ap.add_argument("--out", default=str(Path(__file__).with_name("quality.md")))
    a = ap.parse_args()
    data = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
    cfg = load_serializer_config(a.config)
    sets = {"real stones with meshes": list(eesd_stones(data / "stones-eesd20", names=["2", "3", "9", "10", "15", "18", "19", "20"])),
            "synthetic blobs (stand-in for mbgen.synth)": [blob(s) for s in range(a.synthetic)]}
    lines = [f"# serializer `{a.config}` quality ({time.strftime('%Y-%m-%d %H:%M')}, {platform.node()}, "
             f"{os.cpu_count()} shared CPU cores)", "",
             "One batched `fit_hulls` call per set (first call includes JIT compile; 'warm' is a second call).", ""]
    for name, grains in sets.items():
        t = time.perf_counter()
        hulls = [hull_from_config(p, cfg, normals=nr, name=nm) for nm, p, nr, _ in grains]
        res = fit_hulls(hulls, cfg, seed=0)
        first = (time.perf_counter() - t) / len(grains)
        t = time.perf_counter()
        hulls = [hull_from_config(p, cfg, normals=nr, name=nm) for nm, p, nr, _ in grains]
        fit_hulls(hulls, cfg, seed=0)
        warm = (time.perf_counter() - t) / len(grains)
        mets = [fit_metrics(_to_input_frame(h, r["k"], r["centers"]), h.from_frame(h.points), mesh=g[3])
                for g, h, r in zip(grains, hulls, res)]
        lines += [f"## {name}", "", "| grain | IoU | RMS(f−1) | vol err | area err | dist mean | dist max |",
                  "|---|---|---|---|---|---|---|"]
        for g, m in zip(grains, mets):
            lines.append(f"| {g[0]} | {m['iou']:.3f} | {m['rms']:.3f} | {m['vol_err']:+.3f} | {m['area_err']:+.3f} | "
                         f"{m['dist_mean']:.4f} | {m['dist_max']:.3f} |")
        iou = np.array([m["iou"] for m in mets])
        lines += ["", f"median IoU **{np.median(iou):.3f}**, 10th percentile {np.percentile(iou, 10):.3f}; "
                  f"seconds per grain: {warm:.2f} warm, {first:.2f} first call (incl. compile)", ""]
        print("\n".join(lines[-len(grains) - 6:]), flush=True)
    Path(a.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
