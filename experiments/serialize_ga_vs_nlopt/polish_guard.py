"""The occupancy polish after an NLopt start: IoU, Eq. 10 and volume error per grain, polish on and off.

    cd experiments/serialize_ga_vs_nlopt && python polish_guard.py [count]

Fits the first `count` (default 4) Ottawa-like grains of compare.py with the default serializer
and with NLopt GN_CRS2_LM and G_MLSL_LDS (656 evaluations, the GA's budget), each with the
occupancy polish on (the default) and off. Run at a commit before the polish guard (434c2ef) and
after it (15b3b01) to see what the guard does; README.md, section "Occupancy polish".
"""

import sys

from compare import ottawa
from mbgen.serialize.fit import fit_grains, serializer_config

count = int(sys.argv[1]) if len(sys.argv) > 1 else 4
grains = ottawa(count)
off = {"occupancy": {"enabled": False}}
runs = [("default", "default", {})]
for alg in ("GN_CRS2_LM", "G_MLSL_LDS"):
    nl = {"optimizer": {"algorithm": alg, "maxeval": 656}}
    runs += [(alg, "nlopt", nl), (f"{alg}, no polish", "nlopt", {**nl, **off})]
print("config | IoU per grain | F final | live control points | volume error")
for label, name, ov in runs:
    rs = fit_grains(grains, serializer_config(name, ov), seed=0)
    m = [r["metrics"] for r in rs]
    print(label, "|", [round(x["iou"], 3) for x in m], "|", [round(x["F_gs"], 1) for x in m], "|",
          [int(x["active"]) for x in m], "|", [round(float(x["vol_err"]), 3) for x in m], flush=True)
