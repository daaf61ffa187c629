"""Stage `evaluate`: shape features of parents, clones and baselines, their comparison and novelty
(SPEC §5, paper Appendix B).

The clones' features, the cost that grows with the clone count, are measured in chunks of
`evaluate.chunk` clones, each written to evaluate/parts/ as soon as it is done (atomically, with
a fingerprint of the clones file and the feature options), so an interrupted run resumes where
it stopped. `shard`/`num_shards` split them for a cluster launcher as serialize's do: shard i
measures chunks i, i + N, ... and stops there (no manifest: the stage is not done); a plain run
(num_shards=1) then reads every finished chunk, measures what is missing, the parents and the
baselines, and writes the comparison.
"""

from __future__ import annotations

import hashlib
import json
import logging
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pandas as pd

from mbgen import plots
from mbgen.compare import (STATISTICS, compare_populations, comparison_markdown, gaussian_baseline, jitter_baseline,
                           novelty)
from mbgen.config import AppConfig
from mbgen.features import FEATURES, _items, shape_features_alongside, shape_features_many
from mbgen.generate import validity_options
from mbgen.io.files import atomic_write
from mbgen.metaball import AvatarSet
from mbgen.workers import process_pool

log = logging.getLogger(__name__)

_FEATURE_OPTIONS = ("resolution", "directions", "candidates", "refine_evals", "scanlines")


def _write_csv(df: pd.DataFrame, path: Path) -> Path:
    atomic_write(path, lambda t: df.to_csv(t))
    return path


def _chunk_fingerprint(clones_sha: str, options: dict, start: int, stop: int) -> str:
    """What a chunk of clone features depends on: the clones file, the feature options, the chunk's
    range and the installed mbgen's code (`mbgen.pipeline.code_version`: a part written by other code
    is measured again)."""
    from mbgen.pipeline import code_version

    key = {"clones": clones_sha, "start": start, "stop": stop, "mbgen_version": code_version(),
           **{k: options[k] for k in _FEATURE_OPTIONS}}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


def _part(parts: Path, start: int, stop: int) -> Path:
    return parts / f"clones_{start:07d}_{stop:07d}.csv"


def _load_part(path: Path, fingerprint: str) -> pd.DataFrame | None:
    """A finished chunk's table, or None when it is missing, damaged or from other inputs."""
    try:
        with open(path) as fh:
            if fh.readline().strip() != f"# fingerprint {fingerprint}":
                return None
            df = pd.read_csv(fh, index_col=0)
    except (OSError, ValueError, pd.errors.ParserError):
        return None
    return df if "error" in df else None


def _save_part(path: Path, df: pd.DataFrame, fingerprint: str) -> None:
    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write(f"# fingerprint {fingerprint}\n")
            df.to_csv(fh)

    atomic_write(path, write)


def _clone_features(clones: AvatarSet, clones_sha: str, options: dict, parts: Path, *, chunk: int, shard: int,
                    num_shards: int, extras=None) -> tuple[pd.DataFrame | None, pd.DataFrame]:
    """The clones' feature table from evaluate/parts/ (measuring this shard's missing chunks), and the
    table of the items `extras()` returns, measured in the same worker pool.

    `extras` (a plain run's: parents and baselines; a shard run has none) is called once, in this
    process, while the spawned workers measure the first missing chunk (the baselines' validity
    checks run on one core); with no chunk missing, it is called before measuring its items alone.
    Returns (clones' table, or None for a shard run; the extras' table, empty without extras).
    """
    parts.mkdir(parents=True, exist_ok=True)
    spans = [(a, min(a + chunk, len(clones))) for a in range(0, len(clones), chunk)]
    mine = spans[shard::num_shards]
    have, todo = {}, []
    for a, b in mine:
        fp = _chunk_fingerprint(clones_sha, options, a, b)
        df = _load_part(_part(parts, a, b), fp)
        if df is None:
            todo.append((a, b, fp))
        else:
            have[a] = df
    log.info("evaluate: clone features in %d chunks of %d (shard %d of %d: %d chunks, %d already measured)",
             len(spans), chunk, shard, num_shards, len(mine), len(mine) - len(todo))
    items = _items(clones)
    names = list(clones.names)
    # the extras share the pool of the first missing chunk: spawning workers costs seconds each;
    # each chunk is written once measured, so an interruption loses one chunk
    extra_table = pd.DataFrame()
    for j, (a, b, fp) in enumerate(todo):
        table, more = shape_features_alongside(items[a:b], extras if j == 0 else None, errors="nan", **options)
        if j == 0 and extras is not None:
            extra_table = more
        table.index = pd.Index(names[a:b], name="name")
        _save_part(_part(parts, a, b), table, fp)
        have[a] = table
    if extras is not None and not todo:
        extra_table = shape_features_many(extras(), errors="nan", **options)
    if num_shards > 1:
        return None, extra_table
    return pd.concat([have[a] for a, _ in spans]), extra_table


def _compare_and_novelty(populations, tables_of, measured, pf, parents, ev, out, tables, novel, metrics) -> list[Path]:
    """Each population's feature table, comparison with the parents and novelty, written and put into
    `tables`, `novel` and `metrics`; the files written."""
    files = []
    for name, pop in populations.items():
        df, ok = tables_of[name], measured[name]
        files.append(_write_csv(df, out / f"features_{name}.csv"))
        prefix = "" if name == "clones" else f"{name}/"
        metrics[f"{prefix}n"] = float(len(pop))
        metrics[f"{prefix}unmeasurable"] = float((~ok).sum())
        kept = pop.take(ok)
        tables[name] = compare_populations(pf, df[ok])
        novel[name], per = novelty(
            pf, df[ok], parents.physical(), kept.physical(),
            canonical=bool(ev.novelty.canonical),
            copy_factor=float(ev.novelty.copy_factor),
            max_copy_rate=float(ev.novelty.max_copy_rate),
            min_nn_ratio=float(ev.novelty.min_nn_ratio),
        )
        files.append(_write_csv(per, out / f"novelty_{name}.csv"))
        # ks_p beside the four statistics, so that a report can say whether a KS test rejects
        for key, row in tables[name].iterrows():
            for stat in (*STATISTICS, "ks_p"):
                metrics[f"{prefix}{key}/{stat}"] = float(row[stat])
        for stat, val in novel[name].items():
            metrics[f"{prefix}novelty/{stat}"] = float(val)
    return files


def run(cfg: AppConfig, ctx) -> dict[str, float]:
    """Features of parents and clones (and baselines), comparison, novelty, plots.

    Reads ``serialize/avatars.npz`` and ``generate/clones.npz``; writes into ``evaluate/``:
    ``features_<population>.csv``, ``comparison.csv`` and ``comparison.md``, ``novelty_<generator>.csv``,
    ``novelty.json`` and ``densities_<generator>.png/.pdf``. Logs ``<feature>/<statistic>`` for
    the clones, ``<baseline>/<feature>/<statistic>`` for the baselines and ``novelty/...``.
    """
    ev = cfg.evaluate
    shard, num_shards = int(ev.shard), int(ev.num_shards)
    parents = AvatarSet.load(ctx.artefact("serialize", "avatars.npz"))
    clones_path = ctx.artefact("generate", "clones.npz")
    clones = AvatarSet.load(clones_path)
    if len(parents) < 2:
        raise ValueError(f"{ctx.artefact('serialize', 'avatars.npz')}: {len(parents)} parents; the comparison needs at least 2")
    if len(clones) == 0:
        raise ValueError(f"{clones_path}: no clones to evaluate")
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
    from mbgen.pipeline import file_sha256

    clones_sha = file_sha256(clones_path)
    if num_shards > 1:
        _clone_features(clones, clones_sha, options, out / "parts", chunk=int(ev.chunk), shard=shard,
                        num_shards=num_shards)
        # a shard is part of the stage: a plain run merges the chunks and writes the comparison
        return {"clones": float(len(clones)), "complete": 0.0}
    rng = np.random.default_rng(int(ev.seed))
    # never more baseline avatars than clones: they are compared with the clones
    count = min(int(ev.baselines.count), len(clones)) if ev.baselines.count is not None else len(clones)
    populations = {"clones": clones}
    # the baselines pass the validity check the clones passed, and are drawn until as many are kept
    validate = validity_options(cfg.generate.validate)
    others, spans = {"parents": parents}, {}

    def draw_others() -> list:
        """The baselines, drawn while the clones' first chunk is measured; the items of the parents
        and the baselines, to measure in the same pool."""
        if ev.baselines.gaussian.enabled:
            populations["gaussian"] = gaussian_baseline(parents, count, rng, variance=float(ev.baselines.gaussian.variance),
                                                        validate=validate)
        if ev.baselines.jitter.enabled:
            populations["jitter"] = jitter_baseline(parents, count, rng, jitter=float(ev.baselines.jitter.scale),
                                                    validate=validate)
        others.update({a: b for a, b in populations.items() if a != "clones"})
        items = []
        for name, pop in others.items():
            spans[name] = slice(len(items), len(items) + len(pop))
            items += _items(pop)
        return items

    files: list[Path] = []
    clone_table, table = _clone_features(clones, clones_sha, options, out / "parts", chunk=int(ev.chunk), shard=0,
                                         num_shards=1, extras=draw_others)
    tables_of = {"clones": clone_table}
    for name, pop in others.items():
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
    tables, novel, metrics = {}, {}, {}
    metrics["n_parents"] = float(len(parents))
    measured = {name: tables_of[name][list(FEATURES)].notna().all(axis=1).to_numpy() for name in populations}
    for name, ok in measured.items():
        if ok.sum() < 2:
            raise ValueError(f"{name}: only {int(ok.sum())} of {len(ok)} avatars could be meshed; nothing to compare")
    feats = {name: tables_of[name][ok] for name, ok in measured.items()}
    figures = [(pf, df, out / f"densities_{name}", dict(label=name, units=parents.units, formats=tuple(ev.plots.formats),
                                                      bins=int(ev.plots.bins))) for name, df in feats.items()]
    with ExitStack() as stack:
        drawn = None
        if int(ev.workers) > 1 and len(figures) > 1 and figures[0][3]["formats"]:
            # the baselines' figures (seconds of matplotlib each) in a spawned process while this one
            # computes novelty (a process: matplotlib's drawing holds the GIL), the clones' here after it
            drawn = stack.enter_context(process_pool(1)).submit(plots.density_figures, figures[1:])
            figures = figures[:1]
        files += _compare_and_novelty(populations, tables_of, measured, pf, parents, ev, out, tables, novel, metrics)
        files += plots.density_figures(figures)
        if drawn is not None:
            files += drawn.result()
    long = pd.concat({g: t for g, t in tables.items()}, names=["generator"])
    files.append(_write_csv(long, out / "comparison.csv"))
    md = comparison_markdown(tables, novel, units=parents.units)
    atomic_write(out / "comparison.md", lambda t: Path(t).write_text(md))
    files.append(out / "comparison.md")
    atomic_write(out / "novelty.json", lambda t: Path(t).write_text(json.dumps(novel, indent=1)))
    files.append(out / "novelty.json")
    # the returned headline numbers go into the manifest and the pipeline logs them; the rest is
    # logged here (each key once) and kept in comparison.csv
    head = {k: v for k, v in metrics.items() if "/" not in k or k.startswith("novelty/")}
    for stat in ("mean_err", "std_err", "ks"):
        head[f"mean_{stat}"] = float(tables["clones"][stat].mean())
    ctx.log_metrics({k: v for k, v in metrics.items() if k not in head})
    for path in files:
        ctx.log_artifact(path)
    return head
