"""Stage registry, run-folder layout and the hand-over of artefacts between stages.

A run folder holds one sub-folder per stage. A stage writes its files there and, last of all,
``<stage>/DONE.json``: its manifest, with the sha256 of every file it wrote and of every earlier
stage's file it read. A stage counts as finished only while its manifest parses and every file
still has the recorded content; a later stage whose recorded inputs no longer match the earlier
stage's files (checked back through the chain) is stale. So a run folder never vouches for
files that an interrupted run, a failed rerun or a rerun of an earlier stage changed.

Stage functions have the signature ``run(cfg, ctx) -> dict[str, float]`` and live in their own
modules; they are imported only when the stage runs, so ``import mbgen`` stays light.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Callable

from mbgen.io.files import atomic_write

log = logging.getLogger(__name__)

__all__ = [
    "STAGES", "StageContext", "NotFinished", "StaleStage", "run_pipeline", "run_stage", "stage_done",
    "load_manifest", "write_manifest",
]

# name -> (module:function, stages whose artefacts it reads)
STAGES: dict[str, tuple[str, tuple[str, ...]]] = {
    "segment": ("mbgen.stages.segment:run", ()),
    "serialize": ("mbgen.stages.serialize:run", ("segment",)),
    "train": ("mbgen.stages.train:run", ("serialize",)),
    "generate": ("mbgen.stages.generate:run", ("train",)),
    "evaluate": ("mbgen.stages.evaluate:run", ("serialize", "generate")),
    "prior_check": ("mbgen.stages.prior_check:run", ("train", "serialize")),
    "export": ("mbgen.stages.export:run", ("generate", "serialize")),
}

# name -> the config groups that hold its options (its child run's params)
STAGE_GROUPS: dict[str, tuple[str, ...]] = {
    "segment": ("data", "segment"),
    "serialize": ("serializer",),
    "train": ("model", "train", "small_set"),
    "generate": ("generate", "small_set"),
    "evaluate": ("evaluate",),
    "prior_check": ("prior_check",),
    "export": ("export",),
}

MANIFEST = "DONE.json"
# the run's headline metrics and tags (what its parent MLflow run carries), for sweep summaries
HEADLINE = "headline.json"
MANIFEST_VERSION = 1


class NotFinished(FileNotFoundError):
    """A stage without a manifest that holds: none, unreadable, or its files changed since."""


class StaleStage(ValueError):
    """A finished stage whose inputs changed after it ran; `stages` lists what to rerun, in order."""

    def __init__(self, message: str, stages: list[str]):
        super().__init__(message)
        self.stages = stages


@dataclasses.dataclass
class StageContext:
    """What a stage needs besides the config: where to write, where earlier artefacts are, the tracker.

    Every artefact a stage reads through `artefact` is recorded with its fingerprint in `inputs`,
    which goes into the stage's manifest. Every final metric (logged without a step) is kept in
    `metrics` and every tag in `tags`, under their full names, for the parent run's headline.
    """

    run_dir: Path
    stage: str
    tracker: Any = None
    inputs: dict[str, dict[str, str]] = dataclasses.field(default_factory=dict)
    metrics: dict[str, float] = dataclasses.field(default_factory=dict)
    tags: dict[str, str] = dataclasses.field(default_factory=dict)
    logged: set[str] = dataclasses.field(default_factory=set)

    @property
    def stage_dir(self) -> Path:
        d = self.run_dir / self.stage
        d.mkdir(parents=True, exist_ok=True)
        return d

    def artefact(self, stage: str, name: str) -> Path:
        """Path of a finished earlier stage's file (or folder); a clear error if that stage has not
        finished or is stale."""
        try:
            manifest = load_manifest(self.run_dir, stage)
        except NotFinished as exc:
            raise NotFinished(
                f"{exc}; run it first, e.g. `mbgen stages=[{stage},{self.stage}] run_dir={self.run_dir}`"
            ) from None
        stale = stale_stages(self.run_dir, [stage])
        if stale:
            raise _stale_error(self.run_dir, stale, [self.stage])
        files = {f: h for f, h in manifest["files"].items() if f == name or f.startswith(name + "/")}
        if not files:
            raise FileNotFoundError(f"{self.run_dir / stage / name}: stage '{stage}' finished but did not write '{name}'")
        self.inputs.setdefault(stage, {}).update(files)
        return self.run_dir / stage / name

    def log_metrics(self, metrics: dict, step: int | None = None) -> None:
        named = {f"{self.stage}/{a}": b for a, b in metrics.items()}
        self.logged.update(named)
        if step is None:
            self.metrics.update({a: float(b) for a, b in named.items() if _is_number(b)})
        if self.tracker is not None:
            self.tracker.log_metrics(named, step=step)

    def set_tags(self, tags: dict) -> None:
        """Tags of the stage's run; the parent run gets them as ``<stage>/<key>``."""
        self.tags.update({f"{self.stage}/{a}": str(b) for a, b in tags.items()})
        if self.tracker is not None:
            self.tracker.set_tags({a: str(b) for a, b in tags.items()})

    def log_artifact(self, path: Path, subdir: str | None = None) -> None:
        if self.tracker is not None:
            self.tracker.log_artifact(path, subdir or self.stage)


# sha256 by (path, inode, size, mtime): a stage's artefacts are checked each time they are read
# and the large ones (models, meshes) must not be hashed again while unchanged
_HASHES: dict[tuple, str] = {}


def file_sha256(path: Path) -> str:
    st = os.stat(path)
    key = (str(path), st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in _HASHES:
        with open(path, "rb") as fh:
            _HASHES[key] = hashlib.file_digest(fh, "sha256").hexdigest()
    return _HASHES[key]


def code_version() -> str:
    """The installed mbgen as the resumable parts' fingerprints name it: its version and a digest of
    its Python sources and configs, so that a part written by other code (an edited checkout, whose
    version number has not moved) is made again on resume instead of being joined to this code's."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        from mbgen import __version__

        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for p in sorted(root.rglob("*")):
            # not a run's .hydra/ record or any other hidden folder a run may leave in the package
            hidden = any(part.startswith(".") for part in p.relative_to(root).parts)
            if p.suffix in (".py", ".yaml") and p.is_file() and not hidden:
                h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
        _CODE_VERSION = f"{__version__}+{h.hexdigest()[:16]}"
    return _CODE_VERSION


_CODE_VERSION: str | None = None


def load_manifest(run_dir: Path, stage: str) -> dict:
    """The stage's manifest once it is checked: it parses, has the schema, and every file it lists
    still has the recorded sha256. Anything else raises `NotFinished` naming the file and why."""
    folder = Path(run_dir) / stage
    path = folder / MANIFEST
    if not path.exists():
        raise NotFinished(f"{folder}: stage '{stage}' has not finished in this run folder (no {MANIFEST})")
    try:
        m = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise NotFinished(f"{path}: not a readable manifest ({exc}); stage '{stage}' counts as not finished") from None
    problem = _schema_problem(m, stage)
    if problem:
        raise NotFinished(f"{path}: {problem}; stage '{stage}' counts as not finished")
    for name, digest in m["files"].items():
        f = folder / name
        if not f.is_file():
            raise NotFinished(f"{f}: listed in {path} but missing; stage '{stage}' counts as not finished")
        if file_sha256(f) != digest:
            raise NotFinished(f"{f}: changed since stage '{stage}' finished (sha256 differs from {path}); "
                              f"stage '{stage}' counts as not finished")
    return m


def _schema_problem(m, stage: str) -> str | None:
    if not isinstance(m, dict):
        return "not a JSON object"
    if m.get("version") != MANIFEST_VERSION:
        return f"manifest version {m.get('version')!r}, expected {MANIFEST_VERSION} (written by another mbgen?)"
    if m.get("stage") != stage:
        return f"manifest of stage {m.get('stage')!r}, expected {stage!r}"
    for key in ("files", "inputs", "metrics"):
        if not isinstance(m.get(key), dict):
            return f"'{key}' is missing or not an object"
    if not all(isinstance(h, str) and len(h) == 64 for h in m["files"].values()):
        return "'files' must map each file to its sha256"
    if not all(isinstance(v, dict) and all(isinstance(h, str) for h in v.values()) for v in m["inputs"].values()):
        return "'inputs' must map each earlier stage to {file: sha256}"
    return None


def stage_done(run_dir: Path, stage: str) -> bool:
    try:
        load_manifest(run_dir, stage)
    except NotFinished:
        return False
    return True


def stale_stages(run_dir: Path, stages: list[str]) -> list[tuple[str, str]]:
    """(stage, why) for every stage in `stages` and their recorded inputs, back through the chain,
    whose inputs changed after it ran; upstream first. The listed stages themselves must be finished."""
    out: dict[str, str] = {}
    seen: set[str] = set()

    def visit(stage: str) -> bool:  # True when `stage` is stale (or its manifest does not hold)
        if stage in seen:
            return stage in out
        seen.add(stage)
        try:
            m = load_manifest(run_dir, stage)
        except NotFinished as exc:
            out[stage] = str(exc)
            return True
        why = None
        for up, files in m["inputs"].items():
            if visit(up):
                why = why or f"it read stage '{up}', which must be rerun first"
                continue
            now = load_manifest(run_dir, up)["files"]
            for name, digest in files.items():
                if now.get(name) != digest:
                    why = why or (f"it read {up}/{name} (sha256 {digest[:12]}), which has changed since "
                                  f"({(now.get(name) or 'gone')[:12]})")
        if why:
            out[stage] = why
        return why is not None

    for s in stages:
        visit(s)
    order = list(STAGES)
    return sorted(out.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order))


def _stale_error(run_dir: Path, stale: list[tuple[str, str]], then: list[str]) -> StaleStage:
    redo = [s for s, _ in stale] + [s for s in then if s not in dict(stale)]
    lines = "; ".join(f"'{s}' is out of date: {why}" for s, why in stale)
    return StaleStage(
        f"{run_dir}: {lines}. Rerun `mbgen stages=[{','.join(redo)}] run_dir={run_dir}` "
        "(or add on_stale=rerun)", redo
    )


def write_manifest(run_dir: Path, stage: str, *, metrics: dict | None = None, inputs: dict | None = None,
                   seconds: float = 0.0) -> Path:
    """Mark `stage` finished with the files now in its folder (their sha256) and the inputs it read."""
    from mbgen import __version__

    folder = Path(run_dir) / stage
    path = folder / MANIFEST
    record = {
        "version": MANIFEST_VERSION,
        "stage": stage,
        "mbgen": __version__,
        "seconds": seconds,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "metrics": {a: _plain(b) for a, b in (metrics or {}).items()},
        "files": {
            p.relative_to(folder).as_posix(): file_sha256(p)
            for p in sorted(folder.rglob("*")) if p.is_file() and p != path
        },
        "inputs": inputs or {},
    }
    atomic_write(path, lambda t: Path(t).write_text(json.dumps(record, indent=1, default=str)))
    return path


def _resolve(stage: str) -> Callable:
    _check_name(stage)
    mod_name, fn_name = STAGES[stage][0].split(":")
    return getattr(importlib.import_module(mod_name), fn_name)


def run_stage(cfg, run_dir: Path, stage: str, tracker=None) -> dict:
    """Run one stage and write its manifest last; returns the stage's metrics.

    A stage that fails leaves the earlier manifest in place: it vouches only for files whose
    content the failed run left as they were (see `load_manifest`).
    """
    return _run_stage(cfg, StageContext(run_dir=Path(run_dir), stage=stage, tracker=tracker))


def _run_stage(cfg, ctx: StageContext) -> dict:
    run_dir, stage = ctx.run_dir, ctx.stage
    fn = _resolve(stage)
    cfg = _typed(cfg)
    t0 = time.time()
    metrics = fn(cfg, ctx) or {}
    seconds = time.time() - t0
    if metrics.pop("complete", 1.0) == 0.0:
        # a stage that did only part of its work (one shard) leaves no manifest
        log.info("stage %s did part of its work (a shard); no %s written", stage, MANIFEST)
        return {**metrics, "seconds": seconds}
    write_manifest(run_dir, stage, metrics=metrics, inputs=ctx.inputs, seconds=seconds)
    return {**metrics, "seconds": seconds}


def _typed(cfg):
    """The typed config stages read; a composed DictConfig (Python callers, tests) is validated here."""
    from mbgen.config import AppConfig, validate

    return cfg if isinstance(cfg, AppConfig) else validate(cfg)


def _plain(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return x


def plan(run_dir: Path, stages: list[str], on_stale: str = "fail") -> list[str]:
    """The stages to run, in order: `stages`, after checking that every earlier stage they read
    and do not run themselves has finished and is up to date. A stale one is an error naming the
    command to rerun, or (on_stale="rerun") is put in the plan before the stages that read it."""
    if on_stale not in ("fail", "rerun"):
        raise ValueError(f"on_stale={on_stale!r}: must be 'fail' or 'rerun'")
    for s in stages:
        _check_name(s)
    read = []
    for i, s in enumerate(stages):
        for dep in STAGES[s][1]:
            if dep in stages[:i] or dep in read:
                continue
            try:
                load_manifest(run_dir, dep)
            except NotFinished as exc:
                raise NotFinished(f"{exc}; run it first, e.g. `mbgen stages=[{dep},{s}] run_dir={run_dir}`") from None
            read.append(dep)
    stale = stale_stages(run_dir, read)
    if not stale:
        return list(stages)
    if on_stale == "fail":
        raise _stale_error(run_dir, stale, stages)
    log.warning("rerunning stale stages: %s", "; ".join(f"{s} ({why})" for s, why in stale))
    order = list(STAGES)
    extra = [s for s, _ in stale if s not in stages]
    return sorted(extra + list(stages), key=order.index)


def run_pipeline(cfg, run_dir: Path) -> dict[str, dict]:
    """Run `cfg.stages` in `run_dir` (see `plan`), tracked as one parent run with a child per stage.

    `cfg` is the validated config (`mbgen.config.validate`)."""
    from mbgen import tracking
    from mbgen.config import to_dict

    run_dir = Path(run_dir)
    cfg = _typed(cfg)
    on_stale = str(cfg.on_stale)
    stages = plan(run_dir, list(cfg.stages), on_stale)
    run_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    plain = to_dict(cfg)
    headline = Headline(run_dir / HEADLINE, list(cfg.tracking.headline))
    with tracking.pipeline_run(plain, run_dir) as tracker:
        if tracker.run_id is not None:
            headline.run = {"uri": tracker.uri, "run_id": tracker.run_id}
        headline.write()
        for s in stages:
            # an earlier stage of this run may have changed what a later one read before
            for again in [x for x in plan(run_dir, [s], on_stale) if x != s]:
                results[again] = _tracked_stage(cfg, plain, run_dir, again, tracker, headline)
            results[s] = _tracked_stage(cfg, plain, run_dir, s, tracker, headline)
        if "generate" in stages and stage_done(run_dir, "serialize") and stage_done(run_dir, "generate"):
            from mbgen.plots import make_gallery

            g = cfg.export.gallery
            try:
                tracker.log_artifact(make_gallery(run_dir, count=int(g.count), resolution=int(g.resolution)), None)
            except ValueError as exc:  # a picture must not cost the run its summary
                log.warning("gallery not drawn: %s", exc)
        summary = write_summary(run_dir, results, headline.metrics)
        tracker.log_artifact(summary, None)
        headline.complete = True
        headline.write()
    return results


def stage_params(plain: dict, stage: str) -> dict[str, str]:
    """The flattened options of a stage's config groups (`STAGE_GROUPS`; the group of its own name
    otherwise) and the seed: its child run's params."""
    from mbgen.tracking import flatten

    groups = STAGE_GROUPS.get(stage, (stage,))
    return {"seed": str(plain.get("seed")), **flatten({g: plain[g] for g in groups if isinstance(plain.get(g), dict)})}


class Headline:
    """The run's headline: the final metrics matching `patterns` and the stages' tags, kept in
    ``headline.json`` (rewritten after each stage, so an interrupted run keeps what it had)."""

    def __init__(self, path: Path, patterns: list[str]):
        self.path, self.patterns = Path(path), patterns
        self.metrics: dict[str, float] = {}
        self.tags: dict[str, str] = {}
        # where the parent run is ({uri, run_id}; empty with tracking off), and whether the
        # pipeline got to its end
        self.run: dict[str, str] = {}
        self.complete = False
        if self.path.exists():  # a rerun in the same folder keeps the stages it does not redo
            try:
                old = json.loads(self.path.read_text())
                self.metrics, self.tags = dict(old["metrics"]), dict(old["tags"])
            except (OSError, ValueError, KeyError, TypeError):
                log.warning("%s: unreadable; starting a new headline", self.path)

    def write(self) -> None:
        record = {"metrics": self.metrics, "tags": self.tags, "run": self.run, "complete": self.complete}
        atomic_write(self.path, lambda t: Path(t).write_text(json.dumps(record, indent=1, sort_keys=True)))

    def add(self, stage: str, metrics: dict[str, float], tags: dict[str, str]) -> tuple[dict, dict]:
        """Keep a finished stage's headline (replacing its earlier one); returns its (metrics, tags)."""
        from mbgen.tracking import matches

        self.metrics = {k: v for k, v in self.metrics.items() if not k.startswith(stage + "/")}
        self.tags = {k: v for k, v in self.tags.items() if not k.startswith(stage + "/")}
        new = {k: v for k, v in metrics.items() if matches(k, self.patterns)}
        self.metrics.update(new)
        self.tags.update(tags)
        self.write()
        return new, tags


def _tracked_stage(cfg, plain: dict, run_dir: Path, stage: str, tracker, headline: Headline) -> dict:
    log.info("stage %s", stage)
    with tracker.stage(stage, params=stage_params(plain, stage)) as child:
        ctx = StageContext(run_dir=Path(run_dir), stage=stage, tracker=child)
        result = _run_stage(cfg, ctx)
        # what the stage returned and did not log itself (each key is logged once)
        rest = {f"{stage}/{a}": b for a, b in result.items() if _is_number(b) and f"{stage}/{a}" not in ctx.logged}
        child.log_metrics(rest)
    # the child's own values win, so that parent and child show the same number under one name
    metrics, tags = headline.add(stage, {**{k: float(v) for k, v in rest.items()}, **ctx.metrics}, ctx.tags)
    tracker.log_metrics(metrics)
    tracker.set_tags(tags)
    return result


def _check_name(stage: str) -> None:
    if stage not in STAGES:
        raise ValueError(f"unknown stage '{stage}'; known stages: {', '.join(STAGES)}")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def write_summary(run_dir: Path, results: dict[str, dict], headline: dict[str, float] | None = None) -> Path:
    """Markdown summary of the run: per-stage seconds, the headline numbers (`headline`: the parent
    run's metrics), the fit report's medians, the feature table and the prior check."""
    lines = ["# mbgen run summary", "", f"run folder: `{run_dir}`", "", "| stage | seconds |", "|---|---|"]
    for s, m in results.items():
        lines.append(f"| {s} | {m.get('seconds', float('nan')):.1f} |")
    said = headline_lines(headline or {})
    if said:
        lines += ["", *said]
    fit = Path(run_dir) / "serialize" / "fit_summary.md"
    if fit.exists():
        lines += ["", "## Fit of the avatars against the grains", "", fit.read_text()]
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


def headline_lines(h: dict[str, float]) -> list[str]:
    """The headline numbers as sentences, one per stage that has them (the metric names are those
    of `tracking.headline`)."""
    out = []
    if "serialize/median_iou" in h and h["serialize/median_iou"] == h["serialize/median_iou"]:
        out.append(f"- fit: volume IoU of the avatars against the true solids median {h['serialize/median_iou']:.3f}"
                   + (f", p10 {h['serialize/p10_iou']:.3f}" if "serialize/p10_iou" in h else "")
                   + (f" ({h['serialize/truth_solids']:.0f} of {h['serialize/grains']:.0f} grains have one)"
                      if "serialize/truth_solids" in h and "serialize/grains" in h else ""))
    if "generate/clones" in h:
        out.append(f"- generate: {h['generate/clones']:.0f} clones kept"
                   + (f" of {h['generate/sampled']:.0f} drawn" if "generate/sampled" in h else ""))
    errs = [f"{word} {100 * h[f'evaluate/{k}']:.1f} %" for k, word in (("mean_mean_err", "mean error"),
                                                                        ("mean_std_err", "std error"))
            if f"evaluate/{k}" in h]
    if errs:
        out.append("- evaluate: clones vs parents, averaged over the features: " + ", ".join(errs)
                   + (f", mean KS {h['evaluate/mean_ks']:.3f}" if "evaluate/mean_ks" in h else ""))
    return out
