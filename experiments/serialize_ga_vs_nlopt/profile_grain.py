"""Seconds per phase of one Ottawa-like grain fitted alone (warm), the code on PYTHONPATH.

    MBGEN_DATA=/work/shared/data PYTHONPATH=../../src python profile_grain.py [--batch B]

Wraps each callee of `mbgen.serialize.fit.fit_hulls` in a timer that blocks on its result, fits
grains 0 and 1 of `ottawa(8)` to compile (two facet buckets), then grains 2-7 one at a time
through the stage's `fit_grains`, and prints the mean seconds per grain of each phase; "rest of
fit_hulls" is what the wrapped phases leave (eager calls between them). With `--batch B`: grains
0..B-1 in one batch to compile, then two batches of B timed (the stage fits `batch` grains at once),
and "wall per grain" adds the fit report.
"""

import functools
import sys
import time

import jax

import mbgen.serialize.fit as F
from compare import ottawa
from mbgen.serialize.fit import fit_grains, serializer_config

acc = {}


def wrap(name):
    f = getattr(F, name)

    @functools.wraps(f)
    def g(*a, **k):
        t = time.perf_counter()
        r = jax.block_until_ready(f(*a, **k))
        acc[name] = acc.get(name, 0.0) + time.perf_counter() - t
        return r

    setattr(F, name, g)


for n in ["hull_from_config", "interior_seed", "init_population", "run_ga", "gradient_search", "occupancy_labels",
          "occupancy_polish", "fit_hulls"]:
    wrap(n)
B = int(sys.argv[sys.argv.index("--batch") + 1]) if "--batch" in sys.argv else 0
cfg = serializer_config("default")
if B:
    grains = ottawa(3 * B)
    fit_grains(grains[:B], cfg, seed=0)
    acc.clear()
    t0 = time.perf_counter()
    for i in range(B, 3 * B, B):
        fit_grains(grains[i:i + B], cfg, seed=0)
    wall = time.perf_counter() - t0
    G = 2 * B
else:
    grains = ottawa(8)
    fit_grains(grains[:1], cfg, seed=0)
    fit_grains(grains[1:2], cfg, seed=0)
    acc.clear()
    for g in grains[2:]:
        fit_grains([g], cfg, seed=0)
    G = len(grains) - 2
fh = acc.pop("fit_hulls")
parts = sum(v for k, v in acc.items() if k != "hull_from_config")
print({k: round(v / G, 3) for k, v in acc.items()}, "fit_hulls", round(fh / G, 3), "rest of fit_hulls", round((fh - parts) / G, 3),
      *(["wall per grain", round(wall / G, 3)] if B else []))
