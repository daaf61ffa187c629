"""CPU milliseconds per avatar of each step of the shape features, in one process.

    PYTHONPATH=src python experiments/bench/feature_stages.py [--count 80] [--warmup 10]

grid = mbgen.grid.metaball_grid (both passes), mc = the features' marching cubes (VTK's
flying edges where mbgen.features has it, since 2026-12-17; skimage's before), surface =
mbgen.features._closed_surface (checks and sums), features = mbgen.features._features (the
principal extents and the largest-shadow search). Seeded bench avatars (mbgen.bench.bench_avatars),
resolution 48, the default options. Run it at two commits to compare them step by step.
"""

import argparse
import inspect
import time

import numpy as np
from skimage import measure

from mbgen import features as F
from mbgen.bench import bench_avatars
from mbgen.grid import metaball_grid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=80)
    ap.add_argument("--warmup", type=int, default=10)
    args = ap.parse_args()
    opt = F._Options()
    # the features' grid since 2026-12-18 (bounds away from the surface); older commits have no option
    grid_options = {"exact": False} if "exact" in inspect.signature(metaball_grid).parameters else {}
    total = dict.fromkeys(("grid", "mc", "surface", "features"), 0.0)
    for i, m in enumerate(bench_avatars(args.count).physical()):
        t0 = time.process_time()
        values, origin, spacing = metaball_grid(np.asarray(m.k), np.asarray(m.centers), resolution=48, **grid_options)
        t1 = time.process_time()
        if hasattr(F, "_flying_edges"):
            verts, faces = F._flying_edges(values)
        else:
            verts, faces, _, _ = measure.marching_cubes(values, level=1.0)
        t2 = time.process_time()
        surface = F._closed_surface(verts * spacing + origin, faces, f"avatar {i}")
        t3 = time.process_time()
        F._features(surface, opt, False)
        t4 = time.process_time()
        if i >= args.warmup:
            for key, dt in zip(total, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                total[key] += dt
    n = args.count - args.warmup
    print("CPU ms per avatar: " + ", ".join(f"{k} {1e3 * v / n:.1f}" for k, v in total.items()) + f", total {1e3 * sum(total.values()) / n:.1f}")


if __name__ == "__main__":
    main()
