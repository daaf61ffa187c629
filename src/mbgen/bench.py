"""Benchmarks: each figure printed beside a baseline measured in the same run (never timed tests).

    python -m mbgen.bench segment [--sizes 256 512]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

# ---------------------------------------------------------------------------------------------
# segment (issue 3): seconds and peak memory of segment_volume on uint16 volumes of n³ voxels,
# beside Otsu + connected-component labelling of the same volume (the least a segmenter does).
# Each size runs in a fresh process so that its peak resident memory is its own.
# ---------------------------------------------------------------------------------------------

_SEGMENT_CHILD = r"""
import json, resource, sys, time
import numpy as np
from scipy import ndimage
from skimage.filters import threshold_otsu
from mbgen.synth.volume import make_volume
from mbgen.segment import segment_volume
n, which = int(sys.argv[1]), sys.argv[2]
tile, _, _ = make_volume("ottawa", 120, seed=0, shape=[128, 128, 128], voxel_size=16.0, margin=0)
reps = -(-n // 128)
vol = np.ascontiguousarray(np.tile(tile, (reps, reps, reps))[:n, :n, :n])
del tile
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
if which == "baseline":
    lab, count = ndimage.label(vol > threshold_otsu(vol))
else:
    res = segment_volume(vol, voxel_size=16.0, denoise="gaussian", markers="peak_local_max", min_distance=140.0)
    count = res.report["grains"]
sec = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
print(json.dumps({"n": n, "which": which, "seconds": sec, "peak_gib": peak / 2**20, "input_peak_gib": base / 2**20, "grains": int(count)}))
"""


def bench_segment(sizes=(256, 512)) -> list[dict]:
    """Segment seconds and peak resident memory (GiB) for n³ uint16 volumes, ours vs baseline."""
    rows = []
    for n in sizes:
        for which in ("baseline", "segment"):
            out = subprocess.run([sys.executable, "-c", _SEGMENT_CHILD, str(n), which], capture_output=True, text=True, check=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            r = rows[-1]
            print(f"{n}³ {which:8s}: {r['seconds']:7.1f} s, peak {r['peak_gib']:.2f} GiB "
                  f"(before the step {r['input_peak_gib']:.2f} GiB), {r['grains']} grains", flush=True)
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m mbgen.bench")
    sub = ap.add_subparsers(dest="what", required=True)
    seg = sub.add_parser("segment", help="segment seconds and peak memory at n³")
    seg.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    args = ap.parse_args(argv)
    if args.what == "segment":
        bench_segment(tuple(args.sizes))


if __name__ == "__main__":
    main()
