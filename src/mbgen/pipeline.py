"""Stage registry, run-folder layout and the hand-over of artefacts between stages.

A run folder holds one sub-folder per stage. A stage writes its files there and, last of all,
``<stage>/DONE.json`` (its manifest: metrics, outputs, finishing time). A stage folder without
that manifest is unfinished: later stages refuse to read it, and re-running the stage resumes or
redoes it. So an interrupted run never leaves output that looks complete.

Stage functions have the signature ``run(cfg, ctx) -> dict[str, float]`` and live in their own
modules; they are imported only when the stage runs, so ``import mbgen`` stays light.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import logging
import time
from pathlib import Path
from typing import Any, Callable

from omegaconf import DictConfig, OmegaConf

from mbgen.io.files import atomic_write

log = logging.getLogger(__name__)

__all__ = ["STAGES", "StageContext", "StageNotImplemented", "run_pipeline", "stage_done"]

# name -> (module:function, stages whose artefacts it reads)
STAGES: dict[str, tuple[str, tuple[str, ...]]] = {
    "segment": ("mbgen.segment.stage:run_segment", ()),
    "serialize": ("mbgen.serialize.stage:run_serialize", ("segment",)),
    "train": ("mbgen.vae.train:run_train", ("serialize",)),
    "generate": ("mbgen.generate:run_generate", ("train",)),
    "evaluate": ("mbgen.compare:run_evaluate", ("serialize", "generate")),
    "prior_check": ("mbgen.prior:run_prior_check", ("train", "serialize")),
    "export": ("mbgen.io.export:run_export", ("generate", "serialize")),
}

MANIFEST = "DONE.json"


class StageNotImplemented(NotImplementedError):
    """A stage whose code has not landed yet."""


@dataclasses.dataclass
class StageContext:
    """What a stage needs besides the config: where to write, where earlier artefacts are, the tracker."""

    run_dir: Path
    stage: str
    tracker: Any = None

    @property
    def stage_dir(self) -> Path:
        d = self.run_dir / self.stage
        d.mkdir(parents=True, exist_ok=True)
        return d

    def artefact(self, stage: str, name: str) -> Path:
        """Path of a finished earlier stage's file; a clear error if that stage has not finished."""
        if not stage_done(self.run_dir, stage):
            raise FileNotFoundError(
                f"{self.run_dir / stage}: stage '{stage}' has not finished in this run folder "
                f"(no {MANIFEST}); run it first, e.g. `mbgen stages=[{stage},{self.stage}] run_dir={self.run_dir}`"
            )
        path = self.run_dir / stage / name
        if not path.exists():
            raise FileNotFoundError(f"{path}: stage '{stage}' finished but did not write '{name}'")
        return path

    def log_metrics(self, metrics: dict, step: int | None = None) -> None:
        if self.tracker is not None:
            self.tracker.log_metrics({f"{self.stage}/{a}": b for a, b in metrics.items()}, step=step)

    def log_artifact(self, path: Path, subdir: str | None = None) -> None:
        if self.tracker is not None:
            self.tracker.log_artifact(path, subdir or self.stage)


def stage_done(run_dir: Path, stage: str) -> bool:
    return (Path(run_dir) / stage / MANIFEST).exists()


def read_manifest(run_dir: Path, stage: str) -> dict:
    return json.loads((Path(run_dir) / stage / MANIFEST).read_text())


def _resolve(stage: str) -> Callable:
    _resolve_name_only(stage)
    target, _ = STAGES[stage]
    mod_name, fn_name = target.split(":")
    try:
        mod = importlib.import_module(mod_name)
    except ModuleNotFoundError as exc:
        if exc.name and (exc.name == mod_name or mod_name.startswith(exc.name + ".")):
            raise StageNotImplemented(f"stage '{stage}' is not implemented yet ({mod_name} is missing)") from exc
        raise
    fn = getattr(mod, fn_name, None)
    if fn is None:
        raise StageNotImplemented(f"stage '{stage}' is not implemented yet ({target} is missing)")
    return fn


def run_stage(cfg: DictConfig, run_dir: Path, stage: str, tracker=None) -> dict:
    """Run one stage and write its manifest last; returns the stage's metrics."""
    fn = _resolve(stage)
    manifest = Path(run_dir) / stage / MANIFEST
    # re-running a finished stage redoes it: the old manifest must not vouch for new files
    # (missing_ok: the shards of an array job start together)
    manifest.unlink(missing_ok=True)
    ctx = StageContext(run_dir=Path(run_dir), stage=stage, tracker=tracker)
    t0 = time.time()
    metrics = fn(cfg, ctx) or {}
    seconds = time.time() - t0
    if metrics.pop("complete", 1.0) == 0.0:
        # a stage that did only part of its work (one shard) leaves no manifest
        log.info("stage %s did part of its work (a shard); no %s written", stage, MANIFEST)
        return {**metrics, "seconds": seconds}
    record = {
        "stage": stage,
        "seconds": seconds,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "metrics": {a: _plain(b) for a, b in metrics.items()},
        "files": sorted(str(p.relative_to(ctx.stage_dir)) for p in ctx.stage_dir.rglob("*") if p.is_file()),
    }
    atomic_write(manifest, lambda t: Path(t).write_text(json.dumps(record, indent=1, default=str)))
    return {**metrics, "seconds": seconds}


def _plain(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return x


def run_pipeline(cfg: DictConfig, run_dir: Path) -> dict[str, dict]:
    """Run `cfg.stages` in order in `run_dir`, tracked as one parent run with a child per stage."""
    from mbgen import tracking

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    stages = list(cfg.stages)
    for s in stages:
        _resolve_name_only(s)
    results: dict[str, dict] = {}
    with tracking.pipeline_run(cfg, run_dir) as tracker:
        for s in stages:
            log.info("stage %s", s)
            with tracker.stage(s) as child:
                results[s] = run_stage(cfg, run_dir, s, tracker=child)
                child.log_metrics({f"{s}/{a}": b for a, b in results[s].items() if _is_number(b)})
        if "generate" in stages and stage_done(run_dir, "serialize") and stage_done(run_dir, "generate"):
            from mbgen.plots import make_gallery

            g = cfg.export.gallery
            try:
                tracker.log_artifact(make_gallery(run_dir, count=int(g.count), resolution=int(g.resolution)), None)
            except ValueError as exc:  # a picture must not cost the run its summary
                log.warning("gallery not drawn: %s", exc)
        summary = write_summary(run_dir, results)
        tracker.log_artifact(summary, None)
    return results


def _resolve_name_only(stage: str) -> None:
    if stage not in STAGES:
        raise ValueError(f"unknown stage '{stage}'; known stages: {', '.join(STAGES)}")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def write_summary(run_dir: Path, results: dict[str, dict]) -> Path:
    """Markdown summary of the run: per-stage seconds and, when evaluate ran, the feature table."""
    lines = ["# mbgen run summary", "", f"run folder: `{run_dir}`", "", "| stage | seconds |", "|---|---|"]
    for s, m in results.items():
        lines.append(f"| {s} | {m.get('seconds', float('nan')):.1f} |")
    table = Path(run_dir) / "evaluate" / "comparison.md"
    if table.exists():
        lines += ["", "## Parents vs clones", "", table.read_text()]
    segmented = Path(run_dir) / "segment" / "report.md"
    if segmented.exists():
        lines += ["", segmented.read_text()]
    verdict = Path(run_dir) / "prior_check" / "verdict.md"
    if verdict.exists():
        lines += ["", "## Prior check", "", verdict.read_text()]
    path = Path(run_dir) / "summary.md"
    atomic_write(path, lambda t: Path(t).write_text("\n".join(lines) + "\n"))
    return path


def config_to_dict(cfg: DictConfig) -> dict:
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
