"""GA vs NLopt global algorithms on the same grains, same evaluation budget and same wall-time budget.

The grains: the 20 real stones of stones-eesd20 (read by `mbgen.load_grains`, the pipeline's
reader; IoU only for the 8 with a closed mesh, the other columns for all 20) and 20 Ottawa-like
grains of `mbgen.synth` (the pipeline's default population; their true meshes give the IoU).
Every fit goes through `mbgen.serialize.fit.fit_grains`, the serialize stage's own function,
one grain at a time so each grain's seconds are its own. Every method is followed by the same
gradient search and occupancy polish (the default serializer's). Writes results.md (medians per set) and results_rows.csv (every grain) beside
this file. Usage (from the repo root):

    MBGEN_DATA=/path/to/shared/data python experiments/serialize_ga_vs_nlopt/compare.py
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

from mbgen.io.grains import Grain, load_grains
from mbgen.serialize.fit import fit_grains, serializer_config
from mbgen.synth import make_grains

ALGORITHMS = ("GN_CRS2_LM", "GN_ISRES", "GN_ESCH", "G_MLSL_LDS")
COLUMNS = ("F_global", "F_final", "rms", "iou", "dist_mean", "seconds", "evals")


def stones(data: Path, count: int) -> list[Grain]:
    folder = data / "stones-eesd20"
    return load_grains(folder, truth_meshes=folder / "meshes")[:count]


def ottawa(count: int, seed: int = 0) -> list[Grain]:
    """Ottawa-like grains exactly as the segment stage makes them for `data.source=synthetic`."""
    return [Grain(name=f"ottawa_{i:05d}", points=m.vertices.copy(), normals=m.vertex_normals.copy(), mesh=m, units="um")
            for i, m in enumerate(make_grains("ottawa", count, seed=seed))]


def methods(ga_evals: int, ga_seconds: float | None):
    """(label, config name, overrides) of each method; NLopt gets the GA's budget."""
    out = [("GA (paper start) + GS", "default", {"init": "random"}),
           ("interior + GA + GS (default)", "default", {})]
    for alg in ALGORITHMS:
        opt = {"algorithm": alg, "maxeval": ga_evals if ga_seconds is None else 10**7,
               "maxtime": 0 if ga_seconds is None else ga_seconds}
        out.append((f"NLopt {alg} + GS", "nlopt", {"optimizer": opt}))
    return out


def run(grains, cfg_name, ov, seed=0):
    cfg = serializer_config(cfg_name, ov)
    fit_grains(grains[:1], cfg, seed=seed)  # compile outside the timing
    rows = []
    for g in grains:
        r = fit_grains([g], cfg, seed=seed)[0]
        m = r["metrics"]
        rows.append(dict(name=g.name, F_global=m["F_ga"], F_final=m["F_gs"], rms=m["rms"], iou=m["iou"],
                         dist_mean=m["dist_mean"], seconds=m["seconds"], evals=m["evals"]))
    return rows


def summarise(rows):
    out = {}
    for key in COLUMNS:
        v = np.array([r[key] for r in rows], dtype=np.float64)
        out[key] = float(np.nanmedian(v)) if np.any(np.isfinite(v)) else float("nan")
    out["n_iou"] = int(np.sum(np.isfinite([r["iou"] for r in rows])))
    return out


def _commit() -> str:
    try:
        here = Path(__file__).resolve().parent
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True, text=True).stdout.strip()
        return sha + ("+uncommitted changes" if dirty else "")
    except OSError:
        return "unknown"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--stones", type=int, default=20, help="first N stones of stones-eesd20")
    ap.add_argument("--synthetic", type=int, default=20, help="Ottawa-like grains of mbgen.synth")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results.md")))
    a = ap.parse_args()
    data = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
    sets = {"real stones (stones-eesd20)": stones(data, a.stones),
            "Ottawa-like synthetic grains (mbgen.synth)": ottawa(a.synthetic)}
    base = serializer_config("default")
    ga_evals = int(base.ga.population) * (1 + 2 * int(base.ga.generations))
    t_start = time.time()
    lines = [f"# GA vs NLopt (measured {time.strftime('%Y-%m-%d %H:%M %Z')}, host {platform.node()}, "
             f"{os.cpu_count()} CPU cores shared with other jobs, no GPU; code {_commit()})", "",
             "    MBGEN_DATA=/work/shared/data python experiments/serialize_ga_vs_nlopt/compare.py"
             + (f" --stones {a.stones}" if a.stones != 20 else "") + (f" --synthetic {a.synthetic}" if a.synthetic != 20 else ""), "",
             "Medians over grains (IoU over the grains with a true mesh: n IoU); F = Σ(f−1)² (Eq. 10) on H after "
             "the global stage and after the gradient search; IoU vs the closed mesh (exact ray-parity grid); "
             "dist = mean surface distance / D_eq; s/grain = the fit (global stage + gradient search + occupancy "
             "polish + hull preparation), compile excluded; evals = evaluations of the objective by the global stage. "
             "Per-grain rows: results_rows.csv.", ""]
    all_rows = []
    for set_name, grains in sets.items():
        for budget in ("same evaluation budget", "same wall-time budget"):
            ga_sec = None
            if budget == "same wall-time budget":
                # the GA alone: no gradient search and no occupancy polish after it
                ga_only = run(grains[:3], "default", {"gs": {"steps": 0}, "occupancy": {"enabled": False}})
                ga_sec = float(np.median([r["seconds"] for r in ga_only]))
            lines += [f"## {set_name}, {len(grains)} grains, {budget}"
                      + (f" ({ga_sec:.2f} s per grain for the global stage: the GA's own time)" if ga_sec
                         else f" ({ga_evals} evaluations)"), "",
                      "| method | F global | F final | RMS(f−1) | IoU (n) | dist | s/grain | evals |",
                      "|---|---|---|---|---|---|---|---|"]
            for label, cname, ov in methods(ga_evals, ga_sec):
                if ga_sec is not None and cname == "default":
                    continue  # the GA's time is the budget: its rows are those of the evaluation-budget table
                rows = run(grains, cname, ov)
                for r in rows:
                    all_rows.append({"set": set_name, "budget": budget, "method": label, **r})
                s = summarise(rows)
                lines.append(f"| {label} | {s['F_global']:.1f} | {s['F_final']:.1f} | {s['rms']:.3f} | "
                             f"{s['iou']:.3f} ({s['n_iou']}) | {s['dist_mean']:.4f} | {s['seconds']:.2f} | {s['evals']:.0f} |")
                print(set_name, budget, lines[-1], flush=True)
            lines.append("")
    lines.append(f"Total run time {(time.time() - t_start) / 60:.1f} min.")
    Path(a.out).write_text("\n".join(lines) + "\n")
    with open(Path(a.out).with_name("results_rows.csv"), "w", newline="") as fh:
        wr = csv.DictWriter(fh, ["set", "budget", "method", "name", *COLUMNS])
        wr.writeheader()
        wr.writerows(all_rows)
    print("wrote", a.out)


if __name__ == "__main__":
    main()
