"""The one place that talks to MLflow.

Layout: one parent run per pipeline run (tags: data set, git commit, sweep id; params: the
flattened resolved config; artefacts: the resolved config and the summary) and one child run per
stage (its metrics, step-wise curves and artefacts). Stage names prefix metric keys
(``evaluate/phi/mean_err``) so that the dashboard sorts and compares them well.
"""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any, Iterator, Mapping

log = logging.getLogger(__name__)

__all__ = ["Tracker", "NullTracker", "StoreError", "pipeline_run", "flatten", "check_reachable"]


class StoreError(RuntimeError):
    """The tracking store cannot be opened or read (a corrupt SQLite file, a bad URI)."""


def flatten(d: Mapping, prefix: str = "") -> dict[str, str]:
    """Flatten nested config into dotted keys with string values (MLflow params)."""
    out: dict[str, str] = {}
    for key, val in d.items():
        name = f"{prefix}{key}"
        if isinstance(val, Mapping):
            out.update(flatten(val, name + "."))
        else:
            out[name] = str(val)
    return out


def check_reachable(uri: str, timeout: float) -> None:
    """Raise ConnectionError with the URI in the message when an HTTP tracking server does not answer."""
    if not uri.startswith(("http://", "https://")):
        return
    try:
        with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout) as resp:
            if resp.status >= 400:
                raise ConnectionError(f"MLflow server {uri} answered HTTP {resp.status}")
    except (urllib.error.URLError, OSError) as exc:
        raise ConnectionError(
            f"MLflow tracking server {uri} is unreachable ({exc}); start it, point tracking.uri at a "
            "running server, set tracking.fallback_to_local=true, or tracking.enabled=false"
        ) from exc


def _git_commit(folder: Path) -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(folder), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class NullTracker:
    """Tracking switched off: every call does nothing."""

    run_id = None

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        pass

    def log_params(self, params: Mapping[str, Any]) -> None:
        pass

    def log_artifact(self, path: Path, subdir: str | None = None) -> None:
        pass

    def set_tags(self, tags: Mapping[str, str]) -> None:
        pass

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator["NullTracker"]:
        yield self


class Tracker:
    """An MLflow run (parent or child) driven through `MlflowClient`, with no global state."""

    def __init__(self, client, run_id: str, experiment_id: str):
        self.client, self.run_id, self.experiment_id = client, run_id, experiment_id

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [
            Metric(key=_metric_key(k), value=float(v), timestamp=now, step=int(step or 0))
            for k, v in metrics.items()
            if v is not None and _finite_number(v)
        ]
        for s in range(0, len(items), 1000):
            self.client.log_batch(self.run_id, metrics=items[s : s + 1000])

    def log_curve(self, key: str, values, steps) -> None:
        """A whole step-wise curve at once (e.g. a training loss)."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(_metric_key(key), float(v), now, int(s)) for v, s in zip(values, steps)]
        for s in range(0, len(items), 1000):
            self.client.log_batch(self.run_id, metrics=items[s : s + 1000])

    def log_params(self, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(k, str(v)[:6000]) for k, v in params.items()]
        for s in range(0, len(items), 100):
            self.client.log_batch(self.run_id, params=items[s : s + 100])

    def set_tags(self, tags: Mapping[str, str]) -> None:
        for k, v in tags.items():
            self.client.set_tag(self.run_id, k, str(v))

    def log_artifact(self, path: Path, subdir: str | None = None) -> None:
        path = Path(path)
        if path.is_dir():
            self.client.log_artifacts(self.run_id, str(path), subdir)
        elif path.exists():
            self.client.log_artifact(self.run_id, str(path), subdir)

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator["Tracker"]:
        from mlflow.utils.mlflow_tags import MLFLOW_PARENT_RUN_ID

        run = self.client.create_run(
            self.experiment_id, run_name=name, tags={MLFLOW_PARENT_RUN_ID: self.run_id, "stage": name}
        )
        child = Tracker(self.client, run.info.run_id, self.experiment_id)
        with _terminated(self.client, child.run_id):
            yield child


@contextlib.contextmanager
def _terminated(client, run_id: str):
    """End the run as FINISHED, FAILED (an error) or KILLED (Ctrl-C, SIGTERM, exit) however the block ends."""
    status = "KILLED"
    try:
        yield
        status = "FINISHED"
    except Exception:
        status = "FAILED"
        raise
    finally:
        client.set_terminated(run_id, status)


def _metric_key(key: str) -> str:
    # MLflow allows alphanumerics, _ - . space / : only
    return "".join(c if c.isalnum() or c in "_-. /:" else "_" for c in key)


def _finite_number(v) -> bool:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return False
    return f == f and f not in (float("inf"), float("-inf"))


def _local_uri(work_dir: Path) -> str:
    return f"sqlite:///{Path(work_dir).resolve() / 'mlflow.db'}"


@contextlib.contextmanager
def pipeline_run(cfg: Mapping, run_dir: Path) -> Iterator[Tracker | NullTracker]:
    """Open the parent run for one pipeline run; children come from `.stage(name)`.

    `cfg` is the resolved config as a plain dict (`mbgen.config.to_dict`).
    """
    tcfg = cfg["tracking"]
    if not tcfg["enabled"]:
        yield NullTracker()
        return
    uri = str(tcfg["uri"])
    try:
        check_reachable(uri, float(tcfg["connect_timeout"]))
    except ConnectionError as exc:
        if not tcfg["fallback_to_local"]:
            raise
        uri = _local_uri(Path(cfg["paths"]["work_dir"]))
        log.warning("%s -- falling back to the local store %s", exc, uri)
    client, exp_id = _open_store(uri, str(tcfg["experiment"]), tcfg.get("artifact_location"))
    tags = {
        "data": str(cfg["data"]["name"]),
        "git_commit": _git_commit(Path(cfg["paths"]["work_dir"])),
        "run_dir": str(run_dir),
        "stages": ",".join(cfg["stages"]),
        **{str(k): str(v) for k, v in (tcfg.get("tags") or {}).items()},
    }
    tags.update(_sweep_id())
    run = client.create_run(exp_id, run_name=Path(run_dir).name, tags=tags)
    tracker = Tracker(client, run.info.run_id, exp_id)
    with _terminated(client, tracker.run_id):
        tracker.log_params(flatten(cfg))
        client.log_dict(tracker.run_id, dict(cfg), "config.yaml")
        yield tracker


def _open_store(uri: str, experiment: str, artifact_location) -> tuple[Any, str]:
    """The client and experiment id; a `StoreError` naming the store when it cannot be read."""
    from mlflow.tracking import MlflowClient

    # MLflow logs noisy alembic migrations on first use of a SQLite store
    logging.getLogger("alembic").setLevel(logging.WARNING)
    try:
        with _store_lock(uri):
            client = MlflowClient(tracking_uri=uri)
            exp = client.get_experiment_by_name(experiment)
            if exp is not None:
                return client, exp.experiment_id
            location = None
            if not uri.startswith(("http://", "https://")) and artifact_location:
                location = Path(str(artifact_location)).resolve().as_uri()
            return client, client.create_experiment(experiment, artifact_location=location)
    except Exception as exc:  # SQLAlchemy, sqlite3 and MLflow each raise their own kinds
        cause = str(getattr(exc, "orig", None) or exc).splitlines()[0]
        where = uri[len("sqlite:///"):] if uri.startswith("sqlite:///") else uri
        raise StoreError(
            f"{where}: not a readable MLflow store ({cause}); move it away or set tracking.uri=... "
            "(or tracking.enabled=false)"
        ) from exc


@contextlib.contextmanager
def _store_lock(uri: str):
    """Serialise the first use of a SQLite store across processes.

    The jobs of a parallel sweep start together; each would create the tables (and the
    experiment) of a new store at once, and SQLite migrations are not safe to race.
    """
    if not uri.startswith("sqlite:///"):
        yield
        return
    import fcntl

    db = Path(uri[len("sqlite:///"):])
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _sweep_id() -> dict[str, str]:
    """Tags that tie the runs of one Hydra multirun together."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        hc = HydraConfig.get()
    except (ValueError, ImportError):
        return {}
    if hc.mode != RunMode.MULTIRUN:
        return {}
    return {"sweep_id": os.path.basename(str(hc.sweep.dir)), "sweep_job": str(hc.job.num)}
