"""The Ottawa-like bar for config overrides (JSON): compare.py's default row alone, shorter.

    MBGEN_DATA=/work/shared/data python ottawa.py '{}' '{"occupancy":{"enabled":false}}'

20 Ottawa-like grains of `mbgen.synth` (seed 0, as compare.py), each fitted alone through the
stage's `fit_grains` (compile outside the timing); prints the median, 10th percentile and minimum
IoU against the true meshes and the median seconds per grain (fit only).
"""

import json
import sys

import numpy as np

from compare import ottawa, run

grains = ottawa(20)
for ov in sys.argv[1:]:
    rows = run(grains, "default", json.loads(ov))
    v = np.array([r["iou"] for r in rows])
    s = np.array([r["seconds"] for r in rows])
    print(ov, f"IoU median {np.median(v):.4f} p10 {np.percentile(v, 10):.4f} min {v.min():.4f}",
          f"s/grain median {np.median(s):.2f}", flush=True)
