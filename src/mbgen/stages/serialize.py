"""Stage `serialize`: every grain of segment/grains.npz -> a metaball avatar (paper Appendix A).

Grains are fitted `batch` at a time (vectorised over grains in one jitted GA/GS,
`mbgen.serialize.fit.fit_grains`) and, with `workers` > 1, batches run in parallel processes.
Each grain's result is written once its batch's fit report is made (serialize/parts/<name>.npz,
atomically; with one process, a report is made while the next batch is fitted, so the parts come
one batch behind the fits), and an interrupted run resumes and skips the grains written.
`shard`/`num_shards` split a data set for a cluster launcher: shard i fits grains i, i + N, i + 2N,
... and writes its own avatars file when N > 1.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np

from mbgen.config import AppConfig
from mbgen.io.files import atomic_write, atomic_write_text
from mbgen.metaball import AvatarSet
from mbgen.serialize.fit import fit_batches, fit_grains, pad_result
from mbgen.serialize.metrics import CLOUD_METRICS, FEATURE_ERRORS, RECON_METRICS, fit_summary_markdown, poor_fits

log = logging.getLogger(__name__)

METRIC_KEYS = ("rms", "iou", "vol_err", "area_err", "dist_mean", "dist_max", *FEATURE_ERRORS, *CLOUD_METRICS, *RECON_METRICS,
               "active", "n", "fit_error", "F_ga", "F_gs", "gs_fallback", "evals", "seconds")


def _part_path(parts: Path, name: str) -> Path:
    return parts / f"{name}.npz"


def _fingerprint(grain, plain: dict) -> str:
    """What a fitted part depends on: the serializer settings that change results, the grain's points
    and the mbgen code that fitted it (`mbgen.pipeline.code_version`).

    A part with another fingerprint (settings, grains or the installed mbgen changed since it was
    written) is refitted on resume instead of being passed off as a result of the current settings.
    """
    import hashlib

    from mbgen.pipeline import code_version

    settings = {a: b for a, b in plain.items() if a not in ("shard", "num_shards", "workers")}
    settings["mbgen_version"] = code_version()
    h = hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(grain.points, dtype=np.float64).tobytes())
    return h.hexdigest()


def _part_done(parts: Path, grain, plain: dict) -> bool:
    path = _part_path(parts, grain.name)
    if not path.exists():
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            return "fingerprint" in z.files and str(z["fingerprint"]) == _fingerprint(grain, plain)
    except Exception:  # a damaged part is refitted
        return False


def _save_part(parts: Path, r: dict) -> None:
    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, k=r["k"], centers=r["centers"], translation=r["translation"], scale=np.float64(r["scale"]),
                     metrics=np.array(json.dumps({a: float(b) for a, b in r["metrics"].items()})),
                     fingerprint=np.array(r["fingerprint"]))

    atomic_write(_part_path(parts, r["name"]), write)


def _load_part(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return dict(k=z["k"], centers=z["centers"], translation=z["translation"], scale=float(z["scale"]),
                    metrics=json.loads(str(z["metrics"])))


def run(cfg: AppConfig, ctx) -> dict[str, float]:
    """Read segment/grains.npz, writes serialize/avatars.npz and fit_report.csv.

    Returns
    -------
    dict with median_iou, median_rms, p10_iou, seconds_per_grain, grains.
    """
    from mbgen.io.grains import GrainSet
    from mbgen.progress import progress

    scfg = cfg.serializer
    shard, num_shards = int(scfg.shard), int(scfg.num_shards)
    if num_shards < 1 or not 0 <= shard < num_shards:
        raise ValueError(f"serializer.shard={shard} / num_shards={num_shards}: need 0 <= shard < num_shards")
    gset = GrainSet.load(ctx.artefact("segment", "grains.npz"))
    grains = gset.grains[shard::num_shards]
    if not grains:
        raise ValueError(f"shard {shard}/{num_shards} of {len(gset.grains)} grains is empty")
    names = [g.name for g in grains]
    truth = {g.name: ("none" if g.mesh is None else (g.truth_note or "closed mesh as given")) for g in grains}
    if len(set(names)) != len(names):
        raise ValueError("segment/grains.npz: grain names are not unique; per-grain results would collide")
    parts = ctx.stage_dir / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    plain = dataclasses.asdict(scfg)
    prints = {g.name: _fingerprint(g, plain) for g in grains}
    todo = [g for g in grains if not _part_done(parts, g, plain)]
    log.info("serialize: %d grains, %d already fitted", len(grains), len(grains) - len(todo))
    B, workers, seed = max(int(scfg.batch), 1), max(int(scfg.workers), 1), int(scfg.seed)
    batches = [todo[i : i + B] for i in range(0, len(todo), B)]
    bar = progress(range(len(todo)), desc="serialize", total=len(todo), enabled=bool(cfg.progress))
    t0 = time.perf_counter()
    # a lone batch is its own shape; in a run of several, the last is padded to B (`fit_grains`' pad_to)
    size = B if len(batches) > 1 else len(todo)
    if workers == 1 or len(batches) <= 1:
        # a batch's fit report is made while the next batch is fitted (`fit_batches`)
        for b, res in zip(batches, fit_batches(batches, scfg, seed=seed, pad_to=size)):
            for r in res:
                _save_part(parts, {**r, "fingerprint": prints[r["name"]]})
            bar.update(len(b))
    else:
        from mbgen.workers import process_pool

        # each worker on its own share of the cores: the fit's kernels are small, and XLA's threads of
        # several processes over the same cores cost more than they bring (mbgen.workers.process_pool)
        with process_pool(workers, pin_cores=True) as ex:
            futs = {ex.submit(fit_grains, b, scfg, seed=seed, pad_to=size): b for b in batches}
            for fut in cf.as_completed(futs):
                for r in fut.result():
                    _save_part(parts, {**r, "fingerprint": prints[r["name"]]})
                bar.update(len(futs[fut]))
    bar.close()
    wall = time.perf_counter() - t0
    res = [_load_part(_part_path(parts, n)) for n in names]
    # n=auto gives each grain its own n: one set holds them padded with k = 0 to the largest
    n_pad = max(len(r["k"]) for r in res)
    res = [pad_result(r, n_pad) for r in res]
    metrics = {key: np.array([r["metrics"].get(key, np.nan) for r in res], dtype=np.float64) for key in METRIC_KEYS}
    avatars = AvatarSet(
        k=np.stack([r["k"] for r in res]), centers=np.stack([r["centers"] for r in res]), names=names,
        translation=np.stack([r["translation"] for r in res]), scale=np.array([r["scale"] for r in res]),
        units=gset.units, source=gset.source, metrics=metrics,
        meta={"serializer": plain, "shard": shard, "num_shards": num_shards},
    ).physical().sorted_by_weight()
    stem = "avatars" if num_shards == 1 else f"avatars_shard{shard:03d}of{num_shards:03d}"
    path = avatars.save(ctx.stage_dir / f"{stem}.npz")
    report = ctx.stage_dir / ("fit_report.csv" if num_shards == 1 else f"fit_report_shard{shard:03d}.csv")

    def write_csv(tmp):
        with open(tmp, "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(["name", *METRIC_KEYS, "truth"])
            for i, n in enumerate(names):
                wr.writerow([n, *(f"{metrics[key][i]:.6g}" for key in METRIC_KEYS), truth[n]])

    atomic_write(report, write_csv)
    ctx.log_artifact(path)
    ctx.log_artifact(report)
    mc = cfg.serializer.metrics
    poor = poor_fits(names, metrics, cloud_p95=float(mc.flag_cloud_p95), iou=float(mc.flag_iou))
    for name, why in poor.items():
        log.warning("serialize: grain %s fitted poorly (%s); its scan may carry inner or stray points "
                    "(serializer.hidden_views=40 removes inner ones)", name, why)
    if num_shards == 1:
        md = fit_summary_markdown(metrics, {g.name: g.truth_note for g in grains}, poor)
        ctx.log_artifact(atomic_write_text(ctx.stage_dir / "fit_summary.md", md))
    done = len(todo)
    summary = {
        "grains": float(len(names)),
        "median_iou": float(np.nanmedian(metrics["iou"])) if np.any(np.isfinite(metrics["iou"])) else float("nan"),
        "p10_iou": float(np.nanpercentile(metrics["iou"], 10)) if np.any(np.isfinite(metrics["iou"])) else float("nan"),
        "median_rms": float(np.median(metrics["rms"])),
        "seconds_per_grain": float(wall / done) if done else float(np.median(metrics["seconds"])),
    }
    # the fit against the true solids, feature by feature: median |relative error| and median signed
    for key in (*FEATURE_ERRORS, "vol_err", "area_err", *CLOUD_METRICS, *RECON_METRICS):
        vals = metrics[key][np.isfinite(metrics[key])]
        if len(vals):
            summary[f"median_{key}"] = float(np.median(vals))
            if key.startswith(("err_", "recon_err_")):
                summary[f"median_abs_{key}"] = float(np.median(np.abs(vals)))
    summary["truth_solids"] = float(np.sum(np.isfinite(metrics["iou"])))
    summary["poor_fits"] = float(len(poor))
    summary["median_n"] = float(np.nanmedian(metrics["n"])) if np.any(np.isfinite(metrics["n"])) else float("nan")
    ctx.log_metrics(summary)
    # a shard is part of the stage: the stage is done when a plain run has merged all shards
    summary["complete"] = float(num_shards == 1)
    return summary
