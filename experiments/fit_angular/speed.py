"""Seconds per grain fitted alone, serializer=default against serializer=angular, as `mbgen.bench
serialize` times its 'alone' figure (10 Ottawa-like grains of `mbgen.synth`, hull + `fit_hulls`,
compile excluded by one warm-up grain per facet bucket, the two configs alternating grain by grain).

    python experiments/fit_angular/speed.py [config ...]
"""

import os
import sys

import numpy as np

from mbgen.bench import fit_seconds_alone
from mbgen.serialize.fit import serializer_config

names = sys.argv[1:] or ["default", "angular"]
sec = fit_seconds_alone({n: serializer_config(n) for n in names}, count=10, seed=0)
for n, v in sec.items():
    print(f"{n}: {np.median(v):.2f} s/grain median (max {np.max(v):.2f})")
print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
