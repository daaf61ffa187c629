"""Read finished runs back from MLflow and write the comparison tables of experiments/ (Markdown).

Usage::

    python -m mbgen.report --uri sqlite:///mlflow.db --study paper_datasets --out experiments/paper_datasets/RESULTS.md
    python -m mbgen.report --sweep-id 2026-12-16_19-12-19-5d14db

A study is the `study` tag that an experiment config puts on its parent runs (`tracking.study`,
or `tracking.tags.study`); a sweep id the tag every job of one `mbgen -m` carries (the sweep
folder's name). Each parent run becomes one row; its stages' metrics (child runs) are merged into
that row under their full names (`evaluate/phi/mean_err`). Without `--vary` the report finds the
params that differ between the runs: the data set alone, or the data set and the seed, give the
paper's tables (Appendix B, KS p-values and W1, what else each run measured), with mean ± sd over
the seeds of a data set; anything else a table with one row per setting.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
import pandas as pd

from mbgen.features import FEATURES

DATA_ORDER = ["ottawa_290", "ottawa_100", "ottawa_10", "cobble_20"]

# The paper's Appendix B (relative errors in %, parents vs 1,000 clones), data sets in DATA_ORDER.
PAPER_APPENDIX_B = {
    "phi": ([2.54, 1.33, 1.09, 0.92], [3.12, 5.90, 3.77, 4.45]),
    "C": ([0.03, 0.01, 0.10, 0.25], [2.56, 8.32, 4.41, 3.46]),
    "Dns": ([2.57, 0.67, 1.29, 0.98], [2.69, 1.53, 9.35, 5.87]),
    "CSF": ([3.87, 5.31, 2.80, 3.25], [11.58, 10.70, 1.94, 4.88]),
    "V": ([2.77, 6.49, 3.72, 0.66], [20.61, 9.87, 1.88, 5.64]),
    "A": ([4.22, 7.45, 3.50, 1.41], [24.21, 14.94, 6.5, 10.65]),
}


# params that say where a run ran, not what it computed
UNCOMPARED = ("param:run_dir", "param:paths.", "param:tracking.", "param:progress")
# the ablation table's columns when --metrics is not given (those the runs have)
DEFAULT_METRICS = ("serialize/median_iou", "generate/clones", "evaluate/mean_mean_err", "evaluate/mean_std_err",
                   "evaluate/mean_ks")


def collect(uri: str, study: str | None = None, experiment: str = "mbgen", *, sweep_id: str | None = None) -> pd.DataFrame:
    """One row per finished parent run of `study` and/or `sweep_id`: its tags, params and all its
    stages' metrics."""
    from mlflow.tracking import MlflowClient

    if not study and not sweep_id:
        raise ValueError("mbgen.report: give a study (--study NAME) or a sweep id (--sweep-id ID)")
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise ValueError(f"{uri}: no MLflow experiment '{experiment}'")
    terms = [f"tags.study = '{study}'"] if study else []
    terms += [f"tags.sweep_id = '{sweep_id}'"] if sweep_id else []
    what = " and ".join(terms)
    parents = client.search_runs(
        [exp.experiment_id], filter_string=f"{what} and attributes.status = 'FINISHED'", max_results=5000
    )
    # the stage runs carry the same tags
    parents = [p for p in parents if "mlflow.parentRunId" not in p.data.tags]
    if not parents:
        raise ValueError(f"{uri}: no finished runs with {what.replace('tags.', '')}")
    rows = []
    for p in parents:
        row = {"run_id": p.info.run_id, "start": p.info.start_time, **{f"param:{k}": v for k, v in p.data.params.items()}}
        row.update({f"tag:{k}": v for k, v in p.data.tags.items()})
        children = client.search_runs([exp.experiment_id], filter_string=f"tags.mlflow.parentRunId = '{p.info.run_id}'")
        for c in children:
            row.update(c.data.metrics)
        rows.append(row)
    df = pd.DataFrame(rows).sort_values("start")
    # a repeated configuration keeps its newest run
    keys = [c for c in df.columns if c.startswith("param:") and c not in ("param:run_dir", "param:paths.work_dir")]
    return df.drop_duplicates(subset=keys, keep="last") if keys else df


def _fmt(x, pct=True) -> str:
    if x is None or pd.isna(x):
        return "–"
    return f"{100 * x:.2f}" if pct else f"{x:.3g}"


def _values(rows: pd.DataFrame, key: str) -> np.ndarray:
    """The finite values of metric `key` over `rows` (none when no run logged it)."""
    if key not in rows:
        return np.array([])
    v = pd.to_numeric(rows[key], errors="coerce").to_numpy(dtype=float)
    return v[np.isfinite(v)]


def _mean_sd(values: np.ndarray, scale: float = 100.0, digits: int = 2) -> str:
    """"m ± sd" over seeds (sd with ddof = 1), the value alone for one seed, "–" for none."""
    if len(values) == 0:
        return "–"
    if len(values) == 1:
        return f"{scale * values[0]:.{digits}f}"
    return f"{scale * values.mean():.{digits}f} ± {scale * values.std(ddof=1):.{digits}f}"


def by_data_set(df: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """The runs per data set (the paper's order first), each data set's runs sorted by seed; an
    error when the runs of one data set differ in more than the seed (they are not repeats)."""
    if "param:data.name" not in df:
        raise ValueError("mbgen.report: the runs carry no data.name param; no table per data set")
    names = list(dict.fromkeys(df["param:data.name"]))
    names = [d for d in DATA_ORDER if d in names] + [d for d in names if d not in DATA_ORDER]
    groups = []
    for d in names:
        rows = df[df["param:data.name"] == d]
        other = [v for v in varying(rows) if v != "seed"] if len(rows) > 1 else []
        if other:
            raise ValueError(f"Appendix B has one column per data set, and {d} has several runs here that differ in "
                             f"{', '.join(other)} (not only the seed); name the params that differ with --vary")
        if "param:seed" in rows:
            rows = rows.assign(_seed=pd.to_numeric(rows["param:seed"], errors="coerce")).sort_values("_seed")
        groups.append((d, rows))
    return groups


def _seeds(rows: pd.DataFrame) -> str:
    return f" ({len(rows)} seeds)" if len(rows) > 1 else ""


def appendix_b_table(df: pd.DataFrame) -> str:
    """Mean and std errors (%) of the features per data set, ours beside the paper's. Several runs
    of a data set that differ only in the seed give mean ± sd over the seeds (sd with ddof = 1);
    below the table, in how many of the paper's reported cells our mean over seeds is lower."""
    groups = by_data_set(df)
    head = "| feature | error | " + " | ".join(f"{d} ours{_seeds(r)} | {d} paper" for d, r in groups) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(groups))]
    better = {d: [0, 0] for d, _ in groups}
    for feat in FEATURES:
        for which, idx in (("mean", 0), ("std", 1)):
            cells = []
            for d, rows in groups:
                ours = _values(rows, f"evaluate/{feat}/{which}_err")
                paper = PAPER_APPENDIX_B.get(feat, ([None] * 4, [None] * 4))[idx]
                pv = paper[DATA_ORDER.index(d)] if d in DATA_ORDER else None
                cells += [_mean_sd(ours), "–" if pv is None else f"{pv:.2f}"]
                if pv is not None and len(ours):
                    better[d][0] += int(100 * ours.mean() < pv)
                    better[d][1] += 1
            lines.append(f"| {feat} | {which} | " + " | ".join(cells) + " |")
    counts = [f"{d} {k} of {n}" for d, (k, n) in better.items() if n]
    if counts:
        lines += ["", "Ours (mean over seeds) below the paper's error in: " + "; ".join(counts) + " reported cells."]
    return "\n".join(lines)


def ks_w1_table(df: pd.DataFrame, alpha: float = 0.05) -> str:
    """Per feature and data set: the two-sample KS test's p-value between parents and clones
    (min and median over seeds) and W1 in parent stds (mean ± sd over seeds); below the table,
    how many features' KS test rejects at `alpha` in at least one seed."""
    groups = by_data_set(df)
    head = "| feature | " + " | ".join(f"{d} KS p min | {d} KS p median | {d} W1{_seeds(r)}" for d, r in groups) + " |"
    lines = [head, "|" + "---|" * (1 + 3 * len(groups))]
    # per data set the features that reject; None where no run logged a p-value
    rejects = {d: None for d, _ in groups}
    for feat in FEATURES:
        cells = []
        for d, rows in groups:
            p = _values(rows, f"evaluate/{feat}/ks_p")
            cells += [f"{p.min():.3g}" if len(p) else "–", f"{np.median(p):.3g}" if len(p) else "–",
                      _mean_sd(_values(rows, f"evaluate/{feat}/w1"), scale=1.0, digits=3)]
            if len(p):
                rejects[d] = (rejects[d] or []) + ([feat] if p.min() < alpha else [])
        lines.append(f"| {feat} | " + " | ".join(cells) + " |")
    said = [f"{d}: {', '.join(f) if f else 'none'}" for d, f in rejects.items() if f is not None]
    if said:
        lines += ["", f"Features whose KS test rejects at p < {alpha:g} in at least one seed: " + "; ".join(said) + "."]
    return "\n".join(lines)


def _verdict(row: pd.Series) -> str:
    """The prior check's verdict from its logged flags (as mbgen.prior.PriorCheck.verdict says it)."""
    flags = {"collapse": "collapse", "location_mismatch": "location mismatch", "scale_mismatch": "scale mismatch"}
    got = {k: row.get(f"prior_check/{k}") for k in (*flags, "not_converged")}
    if any(v is None or pd.isna(v) for v in got.values()):
        return "–"
    raised = [name for k, name in flags.items() if got[k]]
    text = "**" + ", ".join(raised) + "**" if raised else "pass"
    return text + (" (not converged)" if got["not_converged"] else "")


def runs_table(df: pd.DataFrame) -> str:
    """One row per run: what else it measured (grains, clones delivered, rejected draws, the
    acceptance rate, novelty, train time, KL / active units, the prior check's verdict)."""
    def num(row, key, fmt="{:.0f}"):
        v = row.get(key)
        return "–" if v is None or pd.isna(v) else fmt.format(float(v))

    head = ("| data set | seed | grains | clones kept / asked | drawn | rejected: pieces / copies / empty | acceptance rate "
            "| descriptor / shape NN ratio | copying? | train s | KL (nats) / active units | prior check |")
    lines = [head, "|" + "---|" * 12]
    for d, rows in by_data_set(df):
        for _, row in rows.iterrows():
            copying = row.get("evaluate/novelty/copying")
            cells = [
                d, str(row.get("param:seed", "–")), num(row, "serialize/grains"),
                f"{num(row, 'generate/clones')} / {row.get('param:generate.count', '–')}", num(row, "generate/sampled"),
                " / ".join(num(row, f"generate/rejected_{k}") for k in ("pieces", "copies", "empty")),
                num(row, "generate/acceptance_rate", "{:.3f}"),
                f"{num(row, 'evaluate/novelty/descriptor_nn_ratio', '{:.2f}')} / "
                f"{num(row, 'evaluate/novelty/shape_nn_ratio', '{:.2f}')}",
                "–" if copying is None or pd.isna(copying) else ("**yes**" if copying else "no"),
                num(row, "train/seconds"),
                f"{num(row, 'train/kl', '{:.1f}')} / {num(row, 'train/active_units')}",
                _verdict(row),
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def study_tables(df: pd.DataFrame) -> str:
    """The paper study's report: Appendix B, the KS / W1 table and what else each run measured."""
    return "\n\n".join([
        "## Appendix B: relative errors (%) of the clones' feature mean and std, ours beside the paper's",
        appendix_b_table(df),
        "## KS p-values and W1 (in parent standard deviations), parents vs clones",
        ks_w1_table(df),
        "## What else each run measured",
        runs_table(df),
    ])


def ablation_table(df: pd.DataFrame, vary: list[str], metrics: list[str]) -> str:
    """One row per setting of the `vary` params, one column per metric (raw values)."""
    cols = [f"param:{v}" for v in vary]
    head = "| " + " | ".join(vary + metrics) + " |"
    lines = [head, "|" + "---|" * (len(vary) + len(metrics))]
    for _, row in df.sort_values(cols).iterrows():
        cells = [str(row.get(c, "–")) for c in cols] + [_fmt(row.get(m), pct=False) for m in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def varying(df: pd.DataFrame) -> list[str]:
    """The params (without "param:") whose values differ between the rows, one per way of
    splitting the rows: `seed` and the `data.seed` it sets, or `data.name` and the data set's
    other keys, split them alike and the shortest name (a group's `name` first) stands for all. A
    data set's key whose value follows from `data.name` is left out too: one that only some data sets
    set (`data.path` of the scanned stones, None for the synthetic ones) splits the runs more coarsely
    than the name and says nothing it does not. (Only there: any param follows from the seed among a
    data set's seeds, and a param that differs between them is a real difference.)"""
    cols = [c for c in df.columns if c.startswith("param:") and not c.startswith(UNCOMPARED)
            and df[c].astype(str).nunique() > 1]
    cols.sort(key=lambda c: (not c.endswith(".name"), c.count("."), c))
    kept, splits = [], []
    name = pd.factorize(df["param:data.name"].astype(str))[0] if "param:data.name" in df else None
    for c in cols:
        split = tuple(pd.factorize(df[c].astype(str))[0])
        of_the_name = (name is not None and c.startswith("param:data.") and "data.name" in kept
                       and pd.Series(split).groupby(name).nunique().max() == 1)
        if split not in splits and not of_the_name:
            kept.append(c[len("param:"):])
            splits.append(split)
    return kept


def _short_commit(tag) -> str:
    """A run's `git_commit` tag (`mbgen.tracking.code_commit`) shortened: the hash to 7 characters,
    a "-dirty" suffix and "unknown" kept whole."""
    tag = str(tag)
    sha, dirty, _ = tag.partition("-dirty")
    return tag if sha == "unknown" else sha[:7] + ("-dirty" if dirty else "")


def provenance(uri: str, study: str | None, df: pd.DataFrame | None = None, command: str | None = None) -> str:
    """Where and when the table was made, and the command that remakes it."""
    # in the order the runs started (`collect` sorts them so), not alphabetical
    commits = list(dict.fromkeys(_short_commit(c) for c in df["tag:git_commit"])) if df is not None and "tag:git_commit" in df else []
    command = command or f"python -m mbgen.report --uri {uri} --study {study}"
    return (
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} ({platform.processor() or 'cpu'}), "
        f"{_cores()} CPU cores, no GPU" + (f", code at commit {', '.join(commits)}" if commits else "")
        + f"; read back from `{uri}`" + (f", study `{study}`" if study else "") + f" with `{command}`."
    )


def _command(args) -> str:
    """The report's own command line, as given (the table it writes comes back from it)."""
    import shlex

    parts = ["python -m mbgen.report", "--uri", args.uri]
    parts += ["--study", args.study] if args.study else []
    parts += ["--sweep-id", args.sweep_id] if args.sweep_id else []
    parts += ["--experiment", args.experiment] if args.experiment != "mbgen" else []
    parts += ["--vary", *args.vary] if args.vary else []
    parts += ["--metrics", *args.metrics] if args.metrics else []
    parts += ["--out", str(args.out)] if args.out else []
    return " ".join(parts[:1] + [shlex.quote(p) for p in parts[1:]])


def _cores() -> int:
    import os

    return os.cpu_count() or 0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uri", default="sqlite:///mlflow.db")
    ap.add_argument("--study", default=None, help="the runs' `study` tag (tracking.study)")
    ap.add_argument("--sweep-id", default=None, help="the runs' `sweep_id` tag (the sweep folder's name)")
    ap.add_argument("--experiment", default="mbgen")
    ap.add_argument("--vary", nargs="*", default=None,
                    help="params that the study varies (ablation table); default: those that differ between the runs")
    ap.add_argument("--metrics", nargs="*", default=None, help="metric names for the ablation table")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if not args.study and not args.sweep_id:
        ap.error("give --study NAME or --sweep-id ID (or both)")
    df = collect(args.uri, args.study, args.experiment, sweep_id=args.sweep_id)
    vary = args.vary or varying(df)
    # the data sets, each run once or with several seeds: the paper's tables (mean ± sd over seeds)
    if not args.vary and not args.metrics and set(vary) <= {"data.name", "seed"} \
            and any(c.startswith("evaluate/") and c.endswith("/mean_err") for c in df.columns):
        body = study_tables(df)
    else:
        metrics = args.metrics or [m for m in DEFAULT_METRICS if m in df.columns]
        body = ablation_table(df, vary, metrics)
    text = f"{body}\n\n{provenance(args.uri, args.study, df, _command(args))}\n"
    if args.out:
        from mbgen.io.files import atomic_write_text

        atomic_write_text(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
