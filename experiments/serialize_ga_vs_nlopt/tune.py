"""Median IoU of the serializer on chosen stones for each config override given (JSON), batched.

    MBGEN_DATA=/work/shared/data PYTHONPATH=../../src python tune.py 2,3,9,10,15,18,19,20 '{}' '{"gs":{"rounds":2,"steps":400}}'

HOV (env, JSON) overrides the hull preparation only (e.g. HOV='{"outlier_std":3.0}').
"""

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from mbgen.serialize import fit as F
from mbgen.serialize.clouds import eesd_stones
from mbgen.serialize.metrics import fit_metrics

data = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
names = sys.argv[1].split(",")
hcfg = F.load_serializer_config("default", json.loads(os.environ.get("HOV", "{}")))
grains = [(n, F.hull_from_config(p, hcfg, normals=nr), mesh) for n, p, nr, mesh in eesd_stones(data / "stones-eesd20", names)]
for ov in sys.argv[2:]:
    cfg = F.load_serializer_config("default", json.loads(ov))
    t = time.perf_counter()
    res = F.fit_hulls([g[1] for g in grains], cfg)
    tf = time.perf_counter() - t
    ious = [fit_metrics(F._to_input_frame(h, r["k"], r["centers"]), h.from_frame(h.points), mesh=mesh)["iou"]
            for (n, h, mesh), r in zip(grains, res)]
    print(ov, f"s/grain {tf / len(grains):.2f} (incl. compile)", "iou", np.round(ious, 3), f"median {np.median(ious):.4f}")
