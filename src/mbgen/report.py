"""Read finished runs back from MLflow and write the comparison tables of experiments/ (Markdown).

Usage::

    python -m mbgen.report --uri sqlite:///mlflow.db --study paper_datasets --out experiments/paper_datasets/RESULTS.md
    python -m mbgen.report --sweep-id 2026-12-16_19-12-19-5d14db

A study is the `study` tag that an experiment config puts on its parent runs (`tracking.study`,
or `tracking.tags.study`); a sweep id the tag every job of one `mbgen -m` carries (the sweep
folder's name). Each parent run becomes one row; its stages' metrics (child runs) are merged into
that row under their full names (`evaluate/phi/mean_err`). Without `--vary` the report finds the
params that differ between the runs: the data set alone gives the paper's Appendix B table,
anything else a table with one row per setting.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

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


def appendix_b_table(df: pd.DataFrame) -> str:
    """Mean and std errors (%) of the features per data set, ours beside the paper's."""
    twice = df["param:data.name"][df["param:data.name"].duplicated()].unique()
    if len(twice):
        raise ValueError(f"Appendix B has one column per data set, and {', '.join(map(str, twice))} has several runs "
                         "here; name the params that differ with --vary")
    df = df.set_index("param:data.name")
    names = [d for d in DATA_ORDER if d in df.index] + [d for d in df.index if d not in DATA_ORDER]
    head = "| feature | error | " + " | ".join(f"{d} ours | {d} paper" for d in names) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(names))]
    for feat in FEATURES:
        for which, idx in (("mean", 0), ("std", 1)):
            cells = []
            for d in names:
                ours = df.loc[d].get(f"evaluate/{feat}/{which}_err")
                paper = PAPER_APPENDIX_B.get(feat, ([None] * 4, [None] * 4))[idx]
                pv = paper[DATA_ORDER.index(d)] if d in DATA_ORDER else None
                cells += [_fmt(ours), "–" if pv is None else f"{pv:.2f}"]
            lines.append(f"| {feat} | {which} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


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
    other keys, split them alike and the shortest name (a group's `name` first) stands for all."""
    cols = [c for c in df.columns if c.startswith("param:") and not c.startswith(UNCOMPARED)
            and df[c].astype(str).nunique() > 1]
    cols.sort(key=lambda c: (not c.endswith(".name"), c.count("."), c))
    kept, splits = [], []
    for c in cols:
        split = tuple(pd.factorize(df[c].astype(str))[0])
        if split not in splits:
            kept.append(c[len("param:"):])
            splits.append(split)
    return kept


def provenance(uri: str, study: str | None, df: pd.DataFrame | None = None, command: str | None = None) -> str:
    """Where and when the table was made, and the command that remakes it."""
    commits = sorted(set(df["tag:git_commit"].str[:7])) if df is not None and "tag:git_commit" in df else []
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
    if not args.vary and set(vary) <= {"data.name"} and not df["param:data.name"].duplicated().any():
        body = appendix_b_table(df)
    else:
        metrics = args.metrics or [m for m in DEFAULT_METRICS if m in df.columns]
        body = ablation_table(df, vary, metrics)
    text = f"{body}\n\n{provenance(args.uri, args.study, df, _command(args))}\n"
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
