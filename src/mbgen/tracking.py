"""The one place that talks to MLflow.

Layout: one parent run per pipeline run, named from the command's overrides (tags: data set,
study, git commit, sweep id; params: the flattened resolved config; metrics: the headline numbers
of every stage, `tracking.headline`; artefacts: the resolved config and the summary) and one
child run per stage, named by the stage (the study and sweep tags, the stage's own config group
as params, all its metrics, step-wise curves and artefacts). Stage names prefix metric keys
(``evaluate/phi/mean_err``) on parent and child alike, so that the dashboard's columns line up
and one table compares runs without expanding them.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["Tracker", "NullTracker", "StoreError", "pipeline_run", "flatten", "check_reachable", "run_name",
           "matches"]

# tags of the parent that its children carry too, so that a filter on one finds the other
SHARED_TAGS = ("data", "study", "sweep_id", "sweep_job")
# overrides that say where or how a run ran, not what it computed: left out of the run's name
UNNAMED = ("run_dir", "progress", "on_stale", "hydra", "tracking")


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


def _git(folder: Path, *args: str) -> subprocess.CompletedProcess | None:
    # GIT_DIR / GIT_WORK_TREE in the caller's environment would override -C
    env = {k: v for k, v in os.environ.items() if k not in ("GIT_DIR", "GIT_WORK_TREE", "GIT_INDEX_FILE")}
    try:
        return subprocess.run(["git", "-C", str(folder), *args], capture_output=True, text=True, timeout=5, env=env)
    except (OSError, subprocess.SubprocessError):
        return None


def _git_commit(folder: Path) -> str:
    out = _git(folder, "rev-parse", "--verify", "--quiet", "HEAD")
    return (out.stdout.strip() if out is not None and out.returncode == 0 else "") or "unknown"


def code_commit() -> str:
    """The commit of mbgen's own code, read from the folder this module lives in, when that is a
    git checkout that tracks it (an editable install of a clone); "-dirty" appended when the
    package's files differ from that commit (changed, staged or new files). "unknown" for an
    installed wheel, or when mbgen's folder sits inside a repository that does not track it (a
    virtual environment inside a user's project).

    Not the folder `mbgen` was started from: users run it from their own project folder, and the
    run's record must name the code that computed it (before, runs started outside the clone were
    tagged "unknown", or with the user's own repository's commit).
    """
    here = Path(__file__).resolve().parent
    tracked = _git(here, "ls-files", "--error-unmatch", Path(__file__).name)
    if tracked is None or tracked.returncode != 0:
        return "unknown"
    sha = _git_commit(here)
    # changed, staged or new (untracked, not ignored) files under the package folder
    status = _git(here, "status", "--porcelain", "--", ".")
    return sha + ("-dirty" if sha != "unknown" and status is not None and status.stdout.strip() else "")


# most points of a curve sent to MLflow: a 20,000-step training curve took 2.8 s per curve to log
# to a local SQLite store (four curves, ~11 s of the default run's train stage, 2026-12-24), and the
# dashboard draws no more; every step's value stays in the stage's own file (train/history.csv)
CURVE_POINTS = 1000


def curve_points(n: int, max_points: int | None = CURVE_POINTS) -> np.ndarray:
    """Indices of the points of an n-point curve to log: all when n <= max_points (or it is None),
    else every ceil(n / (max_points - 1))-th from the first, and the last (at most max_points)."""
    if max_points is None or n <= max_points:
        return np.arange(n)
    if int(max_points) < 2:
        raise ValueError(f"curve_points: max_points must be >= 2 (a curve keeps its first and last step), got {max_points}")
    every = -(-n // (int(max_points) - 1))
    return np.unique(np.append(np.arange(0, n, every), n - 1))


class NullTracker:
    """Tracking switched off: every call does nothing."""

    run_id = uri = None
    tags: dict[str, str] = {}

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        pass

    def log_curve(self, key: str, values, steps, *, max_points: int | None = CURVE_POINTS) -> None:
        pass

    def log_params(self, params: Mapping[str, Any]) -> None:
        pass

    def log_artifact(self, path: Path, subdir: str | None = None) -> None:
        pass

    def set_tags(self, tags: Mapping[str, str]) -> None:
        pass

    @contextlib.contextmanager
    def stage(self, name: str, *, params: Mapping[str, Any] | None = None) -> Iterator["NullTracker"]:
        yield self


class Tracker:
    """An MLflow run (parent or child) driven through `MlflowClient`, with no global state.

    `tags` are the run's own tags as set at its start (the parent's pass on `SHARED_TAGS`)."""

    def __init__(self, client, run_id: str, experiment_id: str, tags: Mapping[str, str] | None = None,
                 uri: str | None = None):
        self.client, self.run_id, self.experiment_id = client, run_id, experiment_id
        self.tags, self.uri = dict(tags or {}), uri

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

    def log_curve(self, key: str, values, steps, *, max_points: int | None = CURVE_POINTS) -> None:
        """A whole step-wise curve at once (e.g. a training loss), at most `max_points` of it
        (`curve_points`: every j-th step and the last; None: every step)."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        values, steps = np.asarray(values), np.asarray(steps)
        n = min(len(values), len(steps))  # as zip pairs them
        values, steps = values[:n], steps[:n]
        keep = curve_points(n, max_points)
        items = [Metric(_metric_key(key), float(v), now, int(s)) for v, s in zip(values[keep], steps[keep])]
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
        """A file, or a folder as ``<subdir>/<its name>/`` (a model folder stays one folder)."""
        path = Path(path)
        if path.is_dir():
            self.client.log_artifacts(self.run_id, str(path), f"{subdir}/{path.name}" if subdir else path.name)
        elif path.exists():
            self.client.log_artifact(self.run_id, str(path), subdir)

    @contextlib.contextmanager
    def stage(self, name: str, *, params: Mapping[str, Any] | None = None) -> Iterator["Tracker"]:
        """A child run named `name`, with the parent's shared tags and `params`."""
        from mlflow.utils.mlflow_tags import MLFLOW_PARENT_RUN_ID

        tags = {**{k: v for k, v in self.tags.items() if k in SHARED_TAGS}, MLFLOW_PARENT_RUN_ID: self.run_id,
                "stage": name}
        run = self.client.create_run(self.experiment_id, run_name=name, tags=tags)
        child = Tracker(self.client, run.info.run_id, self.experiment_id, tags, self.uri)
        with _terminated(self.client, child.run_id):
            if params:
                child.log_params(params)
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


def matches(key: str, patterns) -> bool:
    """Whether a metric key matches one of the glob `patterns`, where `*` stays within one
    ``/``-separated part (fnmatch's `*` would let ``evaluate/*/ks`` match the baselines'
    ``evaluate/gaussian/phi/ks`` too)."""
    return any(re.fullmatch("[^/]*".join(map(re.escape, str(p).split("*"))), key) for p in patterns)


def run_name(tcfg: Mapping) -> str:
    """The parent run's name: `tracking.run_name`, else the overrides of the Hydra job that runs
    (those of `UNNAMED` left out) joined by commas, else "default"."""
    if tcfg.get("run_name"):
        return str(tcfg["run_name"])
    named = [o for o in _hydra_overrides() if o.split("=", 1)[0].lstrip("+~").split(".")[0].split("/")[0] not in UNNAMED]
    return ",".join(named) or "default"


def _hydra_overrides() -> list[str]:
    try:
        from hydra.core.hydra_config import HydraConfig

        return [str(o) for o in HydraConfig.get().overrides.task]
    except (ValueError, ImportError):  # not inside a Hydra app (a Python caller, a test)
        return []


def study_tag(tcfg: Mapping) -> dict[str, str]:
    """{"study": NAME} from `tracking.study` or `tracking.tags.study`; an error when they disagree."""
    given = {str(v) for v in (tcfg.get("study"), (tcfg.get("tags") or {}).get("study")) if v not in (None, "")}
    if len(given) > 1:
        raise ValueError(f"tracking.study and tracking.tags.study disagree ({' vs '.join(sorted(given))}); set one")
    return {"study": given.pop()} if given else {}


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
    study = study_tag(tcfg)
    client, exp_id = _open_store(uri, str(tcfg["experiment"]), tcfg.get("artifact_location"))
    name = run_name(tcfg)
    tags = {
        "data": str(cfg["data"]["name"]),
        "git_commit": code_commit(),
        # the commit of the folder the run was started from, when it is a repository (a user's project)
        "work_dir_commit": _git_commit(Path(cfg["paths"]["work_dir"])),
        "run_dir": str(run_dir),
        "stages": ",".join(cfg["stages"]),
        "overrides": " ".join(_hydra_overrides()),
        **{str(k): str(v) for k, v in (tcfg.get("tags") or {}).items()},
        **study,
    }
    tags.update(_sweep_id())
    # the SQL store keeps names to 250 characters; the whole list is in the `overrides` tag
    run = client.create_run(exp_id, run_name=name if len(name) <= 250 else name[:249] + "…", tags=tags)
    tracker = Tracker(client, run.info.run_id, exp_id, tags, uri)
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
