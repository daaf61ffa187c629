"""Seconds per grain fitted alone, serializer=default against serializer=angular, as `mbgen.bench
serialize` times its 'alone' figure (10 Ottawa-like grains of `mbgen.synth`, hull + `fit_hulls`,
compile excluded by one warm-up grain per facet bucket, the two configs alternating grain by grain).

    python experiments/fit_angular/speed.py [config ...]
"""

import os
import sys
import time

import numpy as np

from mbgen.io.grains import Grain
from mbgen.serialize.fit import _bucket, fit_hulls, grain_id, hull_from_config, serializer_config
from mbgen.synth import make_grains

names = sys.argv[1:] or ["default", "angular"]
cfgs = {n: serializer_config(n) for n in names}
grains = [Grain(name=f"ottawa_{i:05d}", points=m.vertices.copy(), normals=m.vertex_normals.copy(), mesh=m, units="um")
          for i, m in enumerate(make_grains("ottawa", 10, seed=0))]


def fit(g, cfg):
    t = time.perf_counter()
    h = hull_from_config(g.points, cfg, normals=g.normals, seed=0, name=g.name)
    fit_hulls([h], cfg, seed=0, grain_ids=[grain_id(g.name)])
    return time.perf_counter() - t


buckets = {}
for g in grains:
    h = hull_from_config(g.points, cfgs[names[0]], normals=g.normals, seed=0, name=g.name)
    buckets.setdefault(_bucket(len(h.equations)), g)
for g in buckets.values():
    for cfg in cfgs.values():
        fit(g, cfg)
sec = {n: [] for n in names}
for g in grains:
    for n, cfg in cfgs.items():
        sec[n].append(fit(g, cfg))
for n, v in sec.items():
    print(f"{n}: {np.median(v):.2f} s/grain median (max {np.max(v):.2f})")
print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
