"""The summary of a Hydra sweep: one row per job, its overrides and headline metrics.

`SweepSummary` is a Hydra callback (``hydra.callbacks.sweep_summary`` in conf/config.yaml, so
every ``mbgen -m ...`` gets it). When all jobs have returned it reads each job's folder
(``.hydra/overrides.yaml`` and the pipeline's ``headline.json``), writes ``summary.csv`` and
``summary.md`` into the sweep folder, and logs both to each job's parent run in MLflow (as
``sweep/summary.md``; the runs share the tag ``sweep_id``, the sweep folder's name). `summarize`
writes the files for a sweep folder from Python.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import pandas as pd
from hydra.experimental.callback import Callback

from mbgen.io.files import atomic_write
from mbgen.pipeline import HEADLINE

log = logging.getLogger(__name__)

__all__ = ["SweepSummary", "summarize", "sweep_table", "markdown_table", "log_summary"]


def _job_folders(sweep_dir: Path) -> list[Path]:
    jobs = [p.parent.parent for p in Path(sweep_dir).glob("*/.hydra/overrides.yaml")]
    # Hydra numbers the job folders 0, 1, ..., 10: in job order, not in string order
    return sorted(jobs, key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name))


def _run_folder(job: Path) -> Path:
    """Where the job's pipeline ran: its own folder, or the `run_dir` it was given."""
    from omegaconf import OmegaConf

    cfg = job / ".hydra" / "config.yaml"
    run_dir = OmegaConf.load(cfg).get("run_dir") if cfg.exists() else None
    return Path(run_dir) if run_dir else job


def sweep_table(sweep_dir: Path) -> pd.DataFrame:
    """One row per job folder of `sweep_dir`: job, overrides, status, then its headline metrics
    and tags (columns named as on the parent runs, e.g. ``serialize/median_iou``)."""
    from omegaconf import OmegaConf

    rows = []
    for job in _job_folders(sweep_dir):
        overrides = [str(o) for o in OmegaConf.load(job / ".hydra" / "overrides.yaml")]
        # as Hydra lists them: a list value has commas of its own
        row: dict[str, Any] = {"job": job.name, "overrides": " ".join(overrides)}
        path = _run_folder(job) / HEADLINE
        try:
            head = json.loads(path.read_text())
            row["status"] = "finished" if head.get("complete") else "incomplete"
            row["run_id"] = (head.get("run") or {}).get("run_id", "")
            row["run_uri"] = (head.get("run") or {}).get("uri", "")
            row.update(head.get("tags", {}))
            row.update(head.get("metrics", {}))
        except FileNotFoundError:
            row["status"] = "not run"
        except (OSError, ValueError) as exc:
            row["status"] = f"unreadable {path.name} ({exc})"
        rows.append(row)
    if not rows:
        raise FileNotFoundError(f"{sweep_dir}: no job folders (*/.hydra/overrides.yaml) in this sweep folder")
    return pd.DataFrame(rows)


def markdown_table(df: pd.DataFrame) -> str:
    """A plain Markdown table (pandas' `to_markdown` needs the tabulate package, for one table)."""

    def cell(x) -> str:
        if isinstance(x, float):
            return "–" if x != x else f"{x:.4g}"
        return str(x).replace("|", "\\|")

    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def summarize(sweep_dir: Path) -> tuple[Path, Path, pd.DataFrame]:
    """Write ``summary.csv`` and ``summary.md`` (the headline columns: no run ids) into `sweep_dir`."""
    sweep_dir = Path(sweep_dir)
    df = sweep_table(sweep_dir)
    csv, md = sweep_dir / "summary.csv", sweep_dir / "summary.md"
    atomic_write(csv, lambda t: df.to_csv(t, index=False))
    shown = df.drop(columns=[c for c in ("run_id", "run_uri") if c in df.columns])
    text = f"# sweep {sweep_dir.name}\n\n{len(df)} jobs, in `{sweep_dir}`\n\n{markdown_table(shown)}\n"
    atomic_write(md, lambda t: Path(t).write_text(text))
    return csv, md, df


def log_summary(df: pd.DataFrame, files: list[Path]) -> int:
    """Log the summary files to each tracked job's parent run (as ``sweep/...``); returns how many.

    No run of its own: every filter for a study's or a sweep's runs would find it among them."""
    from mlflow.tracking import MlflowClient

    runs = [(u, r) for u, r in zip(df.get("run_uri", []), df.get("run_id", [])) if isinstance(r, str) and r]
    clients: dict[str, MlflowClient] = {}
    for uri, run_id in runs:
        client = clients.setdefault(uri, MlflowClient(tracking_uri=uri))
        for f in files:
            client.log_artifact(run_id, str(f), "sweep")
    return len(runs)


class SweepSummary(Callback):
    """Hydra callback: the sweep's summary table once every job has returned (see the module)."""

    def on_multirun_end(self, config, **kwargs: Any) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir))
        try:
            csv, md, df = summarize(sweep_dir)
        except FileNotFoundError as exc:  # every job failed before Hydra wrote its folder
            log.warning("no sweep summary: %s", exc)
            return
        try:
            logged = log_summary(df, [csv, md])
        except Exception as exc:  # MLflow's and SQLAlchemy's own kinds: the files are written already
            log.warning("sweep summary not logged to MLflow: %s", exc)
            logged = 0
        log.info("sweep summary: %s%s", md, f" (logged to the {logged} jobs' MLflow runs)" if logged else "")

