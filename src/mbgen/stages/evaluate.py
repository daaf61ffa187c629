"""Stage `evaluate`: shape features of parents, clones and baselines, their comparison and novelty
(SPEC §5, paper Appendix B).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from mbgen import plots
from mbgen.compare import (STATISTICS, compare_populations, comparison_markdown, gaussian_baseline, jitter_baseline,
                           novelty)
from mbgen.config import AppConfig
from mbgen.features import FEATURES, _items, shape_features_many
from mbgen.generate import validity_options
from mbgen.io.files import atomic_write
from mbgen.metaball import AvatarSet


def _write_csv(df: pd.DataFrame, path: Path) -> Path:
    atomic_write(path, lambda t: df.to_csv(t))
    return path


def run(cfg: AppConfig, ctx) -> dict[str, float]:
    """Features of parents and clones (and baselines), comparison, novelty, plots.

    Reads ``serialize/avatars.npz`` and ``generate/clones.npz``; writes into ``evaluate/``:
    ``features_<population>.csv``, ``comparison.csv`` and ``comparison.md``, ``novelty_<generator>.csv``,
    ``novelty.json`` and ``densities_<generator>.png/.pdf``. Logs ``<feature>/<statistic>`` for
    the clones, ``<baseline>/<feature>/<statistic>`` for the baselines and ``novelty/...``.
    """
    ev = cfg.evaluate
    parents = AvatarSet.load(ctx.artefact("serialize", "avatars.npz"))
    clones = AvatarSet.load(ctx.artefact("generate", "clones.npz"))
    if len(parents) < 2:
        raise ValueError(f"{ctx.artefact('serialize', 'avatars.npz')}: {len(parents)} parents; the comparison needs at least 2")
    if len(clones) == 0:
        raise ValueError(f"{ctx.artefact('generate', 'clones.npz')}: no clones to evaluate")
    rng = np.random.default_rng(int(ev.seed))
    # never more baseline avatars than clones: they are compared with the clones
    count = min(int(ev.baselines.count), len(clones)) if ev.baselines.count is not None else len(clones)
    populations = {"clones": clones}
    # the baselines pass the validity check the clones passed, and are drawn until as many are kept
    validate = validity_options(cfg.generate.validate)
    if ev.baselines.gaussian.enabled:
        populations["gaussian"] = gaussian_baseline(parents, count, rng, variance=float(ev.baselines.gaussian.variance),
                                                    validate=validate)
    if ev.baselines.jitter.enabled:
        populations["jitter"] = jitter_baseline(parents, count, rng, jitter=float(ev.baselines.jitter.scale),
                                                validate=validate)
    options = dict(
        resolution=int(ev.resolution),
        directions=int(ev.directions),
        candidates=int(ev.candidates),
        refine_evals=int(ev.refine_evals),
        scanlines=int(ev.scanlines),
        workers=int(ev.workers),
        progress=bool(cfg.progress),
    )
    out = ctx.stage_dir
    files: list[Path] = []
    # one table (one worker pool) for every population: spawning workers costs seconds each
    everyone = {"parents": parents, **populations}
    items, spans = [], {}
    for name, pop in everyone.items():
        spans[name] = slice(len(items), len(items) + len(pop))
        items += _items(pop)
    table = shape_features_many(items, errors="nan", **options)
    tables_of = {}
    for name, pop in everyone.items():
        df = table.iloc[spans[name]].copy()
        df.index = pd.Index(pop.names, name="name")
        tables_of[name] = df
    pf = tables_of["parents"].drop(columns="error")
    bad = tables_of["parents"]["error"].notna().to_numpy()
    if bad.any():
        # a parent that cannot be meshed is a broken serialize result, not something to skip
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{ctx.artefact('serialize', 'avatars.npz')}: parent '{parents.names[i]}' cannot be measured "
            f"({tables_of['parents']['error'].iloc[i]}); {int(bad.sum())} such parents"
        )
    files.append(_write_csv(pf, out / "features_parents.csv"))
    tables, novel, feats, metrics = {}, {}, {}, {}
    metrics["n_parents"] = float(len(parents))
    for name, pop in populations.items():
        df = tables_of[name]
        files.append(_write_csv(df, out / f"features_{name}.csv"))
        ok = df[list(FEATURES)].notna().all(axis=1).to_numpy()
        prefix = "" if name == "clones" else f"{name}/"
        metrics[f"{prefix}n"] = float(len(pop))
        metrics[f"{prefix}unmeasurable"] = float((~ok).sum())
        if ok.sum() < 2:
            raise ValueError(f"{name}: only {int(ok.sum())} of {len(pop)} avatars could be meshed; nothing to compare")
        kept = pop.take(ok)
        tables[name] = compare_populations(pf, df[ok])
        feats[name] = df[ok]
        novel[name], per = novelty(
            pf, df[ok], parents.physical(), kept.physical(),
            canonical=bool(ev.novelty.canonical),
            copy_factor=float(ev.novelty.copy_factor),
            max_copy_rate=float(ev.novelty.max_copy_rate),
            min_nn_ratio=float(ev.novelty.min_nn_ratio),
        )
        files.append(_write_csv(per, out / f"novelty_{name}.csv"))
        for key, row in tables[name].iterrows():
            for stat in STATISTICS:
                metrics[f"{prefix}{key}/{stat}"] = float(row[stat])
        for stat, val in novel[name].items():
            metrics[f"{prefix}novelty/{stat}"] = float(val)
    long = pd.concat({g: t for g, t in tables.items()}, names=["generator"])
    files.append(_write_csv(long, out / "comparison.csv"))
    md = comparison_markdown(tables, novel, units=parents.units)
    atomic_write(out / "comparison.md", lambda t: Path(t).write_text(md))
    files.append(out / "comparison.md")
    atomic_write(out / "novelty.json", lambda t: Path(t).write_text(json.dumps(novel, indent=1)))
    files.append(out / "novelty.json")
    for name, df in feats.items():
        files += plots.feature_densities(
            pf, df, out / f"densities_{name}", label=name, units=parents.units,
            formats=tuple(ev.plots.formats), bins=int(ev.plots.bins),
        )
    # the returned headline numbers go into the manifest and the pipeline logs them; the rest is
    # logged here (each key once) and kept in comparison.csv
    head = {k: v for k, v in metrics.items() if "/" not in k or k.startswith("novelty/")}
    for stat in ("mean_err", "std_err", "ks"):
        head[f"mean_{stat}"] = float(tables["clones"][stat].mean())
    ctx.log_metrics({k: v for k, v in metrics.items() if k not in head})
    for path in files:
        ctx.log_artifact(path)
    return head
