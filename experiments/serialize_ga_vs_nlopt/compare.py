"""GA vs NLopt global algorithms on the same grains, same evaluation budget and same wall-time budget.

Writes results.md (Markdown table) beside this file. Usage (from the repo root):

    MBGEN_DATA=/path/to/shared/data python experiments/serialize_ga_vs_nlopt/compare.py \
        --stones 2,3,9,10,15,18,19,20 --synthetic 8 --out experiments/serialize_ga_vs_nlopt/results.md
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import trimesh

from mbgen.serialize.clouds import eesd_stones
from mbgen.serialize.fit import _to_input_frame, fit_hulls, hull_from_config, load_serializer_config
from mbgen.serialize.metrics import fit_metrics


def blob(seed: int):
    """A star-shaped, closed, Ottawa-like stand-in grain (until mbgen.synth lands): an ellipsoid with
    flatness/elongation near Ottawa's 0.77/0.76, its radius modulated by 6 smooth random bumps."""
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    u = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    v = rng.normal(size=(6, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    r = 1.0 + 0.12 * np.sum(rng.uniform(-1, 1, 6) * np.exp(-np.sum((u[:, None] - v[None]) ** 2, -1) / 0.4), axis=1)
    el, fl = rng.normal(0.76, 0.05), rng.normal(0.77, 0.05)
    mesh.vertices = u * r[:, None] * np.array([1.0, el, el * fl]) * 250.0  # µm, D ~ 400
    mesh.fix_normals()
    return f"blob{seed}", mesh.vertices.copy(), mesh.vertex_normals.copy(), mesh


def methods(ga_evals: int, ga_seconds: float | None):
    """(label, config name, overrides) of each method; NLopt gets the GA's budget."""
    out = [("GA (paper start) + GS", "default", {"init": "random"}),
           ("interior + GA + GS (default)", "default", {})]
    for alg in ("GN_CRS2_LM", "GN_ISRES", "GN_ESCH", "G_MLSL_LDS"):
        opt = {"algorithm": alg, "maxeval": ga_evals if ga_seconds is None else 10**7,
               "maxtime": 0 if ga_seconds is None else ga_seconds}
        out.append((f"NLopt {alg} + GS", "nlopt", {"optimizer": opt}))
    return out


def run(grains, label, cfg_name, ov, seed=0):
    cfg = load_serializer_config(cfg_name, ov)
    hulls = [hull_from_config(p, cfg, normals=nr, name=nm) for nm, p, nr, _ in grains]
    fit_hulls(hulls[:1], cfg, seed=seed)  # compile outside the timing
    rows = []
    for (nm, p, nr, mesh), h in zip(grains, hulls):
        t = time.perf_counter()
        r = fit_hulls([h], cfg, seed=seed)[0]
        sec = time.perf_counter() - t
        mb = _to_input_frame(h, r["k"], r["centers"])
        met = fit_metrics(mb, h.from_frame(h.points), mesh=mesh, resolution=48, iou_grid=64)
        evals = len(r["history_ga"]) if cfg.optimizer.name == "nlopt" else \
            int(cfg.ga.population) * (1 + 2 * int(cfg.ga.generations))
        rows.append(dict(F_global=r["F_ga"], F_final=r["F_gs"], seconds=sec, evals=evals, **met))
    return rows


def summarise(rows):
    med = lambda key: float(np.nanmedian([r[key] for r in rows]))
    return med("F_global"), med("F_final"), med("rms"), med("iou"), med("dist_mean"), med("seconds"), med("evals")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--stones", default="2,3,9,10,15,18,19,20")
    ap.add_argument("--synthetic", type=int, default=8)
    ap.add_argument("--out", default=str(Path(__file__).with_name("results.md")))
    a = ap.parse_args()
    data = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
    sets = {"real stones (stones-eesd20)": list(eesd_stones(data / "stones-eesd20", names=a.stones.split(","))),
            "synthetic Ottawa-like blobs": [blob(s) for s in range(a.synthetic)]}
    base = load_serializer_config("default")
    ga_evals = int(base.ga.population) * (1 + 2 * int(base.ga.generations))
    lines = [f"# GA vs NLopt (measured {time.strftime('%Y-%m-%d %H:%M')} on {platform.node()}, "
             f"{os.cpu_count()} CPU cores shared with other jobs)", "",
             "Medians over grains; F = Σ(f−1)² (Eq. 10) on H after the global stage and after GS; "
             "IoU vs the closed mesh (exact ray-parity grid); dist = mean surface distance / D_eq; "
             "seconds per grain excluding compile.", ""]
    for set_name, grains in sets.items():
        for budget, secs in (("same evaluation budget", None), ("same wall-time budget", "ga")):
            ga_sec = None
            if secs == "ga":
                ga_only = run(grains[:2], "", "default", {"gs": {"steps": 0}})
                ga_sec = float(np.median([r["seconds"] for r in ga_only]))
            lines += [f"## {set_name}, {len(grains)} grains, {budget}"
                      + (f" ({ga_sec:.2f} s for the global stage)" if ga_sec else f" ({ga_evals} evaluations)"), "",
                      "| method | F global | F final | RMS(f−1) | IoU | dist | s/grain | evals |",
                      "|---|---|---|---|---|---|---|---|"]
            for label, cname, ov in methods(ga_evals, ga_sec):
                if secs == "ga" and cname == "default":
                    continue  # the GA rows are the same as in the evaluation-budget table
                s = summarise(run(grains, label, cname, ov))
                lines.append(f"| {label} | {s[0]:.1f} | {s[1]:.1f} | {s[2]:.3f} | {s[3]:.3f} | {s[4]:.4f} | {s[5]:.2f} | {s[6]:.0f} |")
                print(lines[-1], flush=True)
            lines.append("")
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("wrote", a.out)


if __name__ == "__main__":
    main()
