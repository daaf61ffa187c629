"""IoU of the serializer on the 8 meshed stones for each config override (JSON), through the stage's own fit.

    MBGEN_DATA=/work/shared/data python tune.py 0,1 '{}' '{"gs":{"rounds":2,"steps":150}}'

The first argument lists the seeds (each override is fitted once per seed; the seed-to-seed spread
of the median is about ±0.005, so compare settings over several). Every fit goes through
`mbgen.serialize.fit.fit_grains` on grains read by `mbgen.load_grains` (the pipeline's path), all
8 stones in one batch. Prints per-stone IoU (mean over seeds), the median per seed and their mean.
"""

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from mbgen.io.grains import load_grains
from mbgen.serialize.fit import fit_grains, serializer_config

data = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
folder = data / "stones-eesd20"
grains = [g for g in load_grains(folder, truth_meshes=folder / "meshes") if g.mesh is not None]
seeds = [int(s) for s in sys.argv[1].split(",")]
print("stones", [g.name for g in grains])
for ov in sys.argv[2:]:
    cfg = serializer_config("default", json.loads(ov))
    t = time.perf_counter()
    iou = np.array([[r["metrics"]["iou"] for r in fit_grains(grains, cfg, seed=s)] for s in seeds])
    per = (time.perf_counter() - t) / len(seeds) / len(grains)
    med = np.median(iou, axis=1)
    print(ov, f"s/grain {per:.2f} (fit + metrics, first call compiles)", "per stone", np.round(iou.mean(0), 3),
          "median per seed", np.round(med, 4), f"mean {med.mean():.4f}", flush=True)
