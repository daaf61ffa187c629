"""Measure synthetic Ottawa-like grains with the Sand Atlas definitions and compare to the real table.

    PYTHONPATH=src python experiments/calibration/calibrate.py --count 500 --seed 0
    PYTHONPATH=src python experiments/calibration/calibrate.py --count 100 roughness=0.08   # try a knob

Knobs default to conf/data/synth/<population>.yaml; key=value arguments override them.
Prints a Markdown table (ours vs atlas, relative errors, pass flags) and exits 1 if any fails.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import yaml

from mbgen.synth import make_grains
from mbgen.synth.measure import compare_to_table, mesh_measures

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("MBGEN_DATA", ROOT / ".." / "shared" / "data"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--population", default="ottawa")
    ap.add_argument("--count", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--voxel-size", type=float, default=7.3, help="the table's scan voxel (µm)")
    ap.add_argument("--table", default=str(DATA / "sand-atlas" / "ottawa-0000009.csv"))
    ap.add_argument("overrides", nargs="*", help="generator knobs, key=value (YAML values)")
    args = ap.parse_args()
    overrides = {k: yaml.safe_load(v) for k, v in (o.split("=", 1) for o in args.overrides)}

    t0 = time.time()
    grains = make_grains(args.population, args.count, seed=args.seed, **overrides)
    t1 = time.time()
    rows = [mesh_measures(g, args.voxel_size) for g in grains]
    t2 = time.time()
    table = compare_to_table(rows, args.table)
    print(f"{args.count} grains, population {args.population}, seed {args.seed}, overrides {overrides or 'none'}")
    print(f"generate {t1 - t0:.1f} s, measure {t2 - t1:.1f} s on {platform.node()} ({platform.processor() or platform.machine()})")
    print()
    print("| feature | atlas mean | ours mean | mean err | atlas std | ours std | std err | within 3 % / 25 % |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in table.iterrows():
        print(f"| {name} | {r.atlas_mean:.4g} | {r['mean']:.4g} | {100 * r.mean_err:+.1f} % | "
              f"{r.atlas_std:.3g} | {r['std']:.3g} | {100 * r.std_err:+.1f} % | {'yes' if r.ok else 'NO'} |")
    return 0 if bool(table.ok.all()) else 1


if __name__ == "__main__":
    sys.exit(main())
