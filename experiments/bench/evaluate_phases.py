"""The evaluate stage alone on a fresh copy of a finished run folder, with each phase's wall time.

    PYTHONPATH=src python experiments/bench/evaluate_phases.py RUN COPY [prof]

RUN: a run folder whose segment, serialize, train and generate stages are done (evaluate/,
prior_check/ and export/ are not copied, so the clones' feature chunks are measured afresh).
COPY is replaced. Prints one JSON line: the stage's wall seconds, the 1-minute load average at the
end and the seconds inside each timed function (the gaussian baseline includes its validity
checks, `check_solids`; the clones' features include the parents' and baselines', measured in the
same worker pool). `prof` adds a cProfile of the calling process (the spawned worker is not in it).
Run it with the old and the new tree's src alternately for a same-input comparison, and compare the
outputs with same_outputs.py.
"""
import functools
import json
import os
import shutil
import sys
import time


def main():
    src, dst = sys.argv[1], sys.argv[2]
    prof = len(sys.argv) > 3 and sys.argv[3] == "prof"
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("evaluate", "prior_check", "export"))
    import mbgen.generate as G
    import mbgen.stages.evaluate as E
    from mbgen import pipeline
    from mbgen.config import compose, validate

    times = {}

    def timed(mod, name):
        f = getattr(mod, name)

        @functools.wraps(f)
        def g(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                times[name] = times.get(name, 0.0) + time.perf_counter() - t

        setattr(mod, name, g)

    for n in ("gaussian_baseline", "jitter_baseline", "_clone_features", "novelty", "compare_populations"):
        timed(E, n)
    timed(E.plots, "feature_densities")
    timed(G, "check_solids")  # compare's baselines import it from mbgen.generate when they run
    cfg = validate(compose(["progress=false", "tracking.enabled=false", f"run_dir={dst}"]))
    t0 = time.perf_counter()
    if prof:
        import cProfile
        import pstats

        pr = cProfile.Profile()
        pr.enable()
    pipeline.run_stage(cfg, dst, "evaluate")
    if prof:
        pr.disable()
        pstats.Stats(pr).sort_stats("cumulative").print_stats(45)
    total = time.perf_counter() - t0
    print(json.dumps({"stage_s": round(total, 2), "load1": os.getloadavg()[0], **{k: round(v, 2) for k, v in times.items()}}))


if __name__ == "__main__":  # the feature workers are spawned: they import this file without running it
    main()
