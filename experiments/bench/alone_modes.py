"""Seconds of each grain of the serialize bench's "alone" measure, repeated in one process.

    PYTHONPATH=src python experiments/bench/alone_modes.py [--count 10] [--reps 2]
    taskset -c 0 env PYTHONPATH=src python experiments/bench/alone_modes.py     # one core

`mbgen.bench.bench_serialize_alone` prints the median over `count` grains; this prints every grain's
seconds (default serializer config, compile excluded, `mbgen.bench.fit_seconds_alone`) for `reps`
rounds, so that a change of the machine's speed during a run shows as a run of slow grains rather
than as a median that moves from one run to the next.
"""

import argparse

import numpy as np

from mbgen.bench import fit_seconds_alone
from mbgen.serialize.fit import serializer_config


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--reps", type=int, default=2)
    args = ap.parse_args()
    cfgs = {"default": serializer_config("default")}
    for rep in range(args.reps):
        sec = np.asarray(fit_seconds_alone(cfgs, args.count, 0)["default"])
        print(f"round {rep}: median {np.median(sec):.3f} s;", " ".join(f"{s:.3f}" for s in sec), flush=True)


if __name__ == "__main__":
    main()
