"""Fit 9 Ottawa-like grains (one alone, then 8 in one batch) with the code on PYTHONPATH and save k, centres
and IoU, so that two trees' fits can be compared bit for bit.

    cd experiments/serialize_ga_vs_nlopt
    MBGEN_DATA=/work/shared/data PYTHONPATH=<tree A>/src python same_fit.py A.npz
    MBGEN_DATA=/work/shared/data PYTHONPATH=<tree B>/src python same_fit.py B.npz
    python same_fit.py --compare A.npz B.npz
"""

import sys

import numpy as np

if sys.argv[1] == "--compare":
    a, b = np.load(sys.argv[2]), np.load(sys.argv[3])
    print({k: bool(np.array_equal(a[k], b[k], equal_nan=True)) for k in a})
    sys.exit(0)

from compare import ottawa  # noqa: E402
from mbgen.serialize.fit import fit_grains, serializer_config  # noqa: E402

grains = ottawa(10)
cfg = serializer_config("default")
res = fit_grains(grains[:1], cfg, seed=0) + fit_grains(grains[1:9], cfg, seed=0)
np.savez(sys.argv[1], k=np.stack([r["k"] for r in res]), centers=np.stack([r["centers"] for r in res]),
         iou=np.array([r["metrics"].get("iou", np.nan) for r in res]))
print(f"{sys.argv[1]}: {len(res)} grains, median IoU {np.nanmedian([r['metrics'].get('iou', np.nan) for r in res]):.4f}")
