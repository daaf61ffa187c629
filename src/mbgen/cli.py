"""`mbgen`: resolve the Hydra config, validate all of it, run the listed stages; nothing else lives here.

User errors (a bad key or value, a missing or stale input, an unreadable tracking store) end in one
line naming the file or key and exit code 2; `-v`/`--verbose` or HYDRA_FULL_ERROR=1 show the
traceback. Ctrl-C and SIGTERM end the MLflow runs as KILLED and exit with 130 / 143.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import secrets
import signal
import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from mbgen.config import AppConfig

log = logging.getLogger("mbgen")

# where new run folders go, relative to the folder mbgen starts in (as hydra.run.dir / hydra.sweep.dir
# in conf/config.yaml, which the CLI replaces with a folder it made itself)
RUNS, SWEEPS = Path("outputs/runs"), Path("outputs/multirun")
# Hydra flags that print something instead of running a job: they get no run folder
NO_JOB = {"--help", "-h", "--hydra-help", "--cfg", "-c", "--info", "-i", "--version", "--shell-completion", "-sc"}
VERBOSE = {"-v", "--verbose"}


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every `finally` (tracking's KILLED status) runs.

    A BaseException, as KeyboardInterrupt is, so that no `except Exception` swallows it."""


def _on_sigterm(signum, frame):
    raise Terminated()


def _stages_help() -> str:
    from mbgen.pipeline import STAGES

    return "\n".join(f"  {s:<12} reads {', '.join(deps) or 'the scans (data=...)'}" for s, (_, deps) in STAGES.items())


# the help template (conf/config.yaml hydra.help) lists the registered stages through this
OmegaConf.register_new_resolver("mbgen.stages", _stages_help, replace=True)


# an absolute path works the same for editable and regular installs
@hydra.main(version_base="1.3", config_path=str(Path(__file__).parent / "conf"), config_name="config")
def _main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    from mbgen import tracking
    from mbgen.config import validate
    from mbgen.pipeline import run_pipeline

    from mbgen.workers import use_compile_cache

    run_dir = Path(cfg.run_dir) if cfg.run_dir else Path(HydraConfig.get().runtime.output_dir)
    try:
        cfg = validate(cfg)
        use_compile_cache(cfg.compile_cache)
        run_pipeline(cfg, run_dir)
    except (ValueError, FileNotFoundError, ConnectionError, tracking.StoreError) as exc:
        if _verbose():
            raise
        log.error("%s", exc)
        sys.exit(2)
    except (KeyboardInterrupt, Terminated) as exc:
        if _verbose():
            raise
        log.error("interrupted; rerun the same command with run_dir=%s to resume", run_dir)
        sys.exit(130 if isinstance(exc, KeyboardInterrupt) else 143)
    summary = run_dir / "summary.md"
    if summary.exists():
        print(summary.read_text())


def _verbose() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR") == "1"


# the config group that holds each stage's options
STAGE_GROUP = {"serialize": "serializer"}
# the config's own top-level keys and groups (AppConfig's fields, so a new one is never missed),
# then those Hydra composes beside them
TOP_LEVEL = {f.name for f in dataclasses.fields(AppConfig)} | {"experiment", "hydra"}


def stage_shorthand(argv: list[str], stages) -> list[str]:
    """`mbgen STAGE key=v ...` -> `mbgen stages=[STAGE] <group>.key=v ...`.

    Bare keys that are not top-level keys or group names belong to the stage's own group, so
    `mbgen export format=vtk run_dir=PATH` means `export.format=vtk`.
    """
    if not argv or argv[0] not in stages:
        return argv
    stage = argv[0]
    group = STAGE_GROUP.get(stage, stage)
    out = [f"stages=[{stage}]"]
    for arg in argv[1:]:
        key = arg.split("=", 1)[0]
        if "=" in arg and not arg.startswith(("-", "+", "~")) and "." not in key and "/" not in key and key not in TOP_LEVEL:
            arg = f"{group}.{arg}"
        out.append(arg)
    return out


def new_folder(root: Path) -> Path:
    """A new, empty folder `root/<date_time>-<random>`, made by this call alone.

    Runs started in the same second (a job array, a script) each get their own folder: the random
    suffix makes a clash unlikely and the exclusive mkdir makes it impossible.
    """
    root.mkdir(parents=True, exist_ok=True)
    while True:
        folder = root / f"{time.strftime('%Y-%m-%d_%H-%M-%S')}-{secrets.token_hex(3)}"
        try:
            folder.mkdir()
            return folder
        except FileExistsError:
            continue


def run_folder_overrides(argv: list[str]) -> list[str]:
    """Hydra overrides that put this run's `.hydra/` and `cli.log` in its run folder.

    With `run_dir=R` that is R (a rerun there keeps the earlier record: its `.hydra/` goes in
    `.hydra/<date_time>-<random>/`); otherwise a new folder from `new_folder`. A folder the user set
    with hydra.run.dir / hydra.sweep.dir is left alone.
    """
    if any(a.split("=", 1)[0] in NO_JOB for a in argv):
        return []
    given = {a.split("=", 1)[0].lstrip("+~"): a.split("=", 1)[1] for a in argv if "=" in a and not a.startswith("-")}
    if "-m" in argv or "--multirun" in argv:
        return [] if "hydra.sweep.dir" in given else [f"hydra.sweep.dir={new_folder(SWEEPS)}"]
    if "hydra.run.dir" in given:
        return []
    run_dir = given.get("run_dir")
    if run_dir in (None, "", "null"):
        return [f"hydra.run.dir={new_folder(RUNS)}"]
    out = [f"hydra.run.dir={run_dir}"]
    if (Path(run_dir) / ".hydra").exists():
        out.append(f"hydra.output_subdir={new_folder(Path(run_dir) / '.hydra').relative_to(run_dir)}")
    return out


def _check_config(argv: list[str]) -> None:
    """Compose and validate the whole config before Hydra starts the job, so that a bad key or
    value ends in one line and exit code 2 and leaves no run folder behind.

    Sweeps (`-m`, whose values are lists) and Hydra's printing flags are left to Hydra.
    """
    from mbgen.config import ConfigError, compose, validate

    if "-m" in argv or "--multirun" in argv or any(a.split("=", 1)[0] in NO_JOB for a in argv):
        return
    overrides = [a for a in argv if not a.startswith("-") and not a.lstrip("+~").startswith(("hydra.", "hydra/"))]
    try:
        validate(compose(overrides))
    except ConfigError as exc:
        if _verbose():
            raise
        print(f"mbgen: {exc}", file=sys.stderr)
        sys.exit(2)


def main() -> None:
    """Console entry point (see `stage_shorthand` for `mbgen STAGE args...`)."""
    from mbgen.config import register_schema
    from mbgen.pipeline import STAGES

    register_schema()
    argv = stage_shorthand(sys.argv[1:], STAGES)
    if any(a in VERBOSE for a in argv):
        os.environ["HYDRA_FULL_ERROR"] = "1"
        argv = [a for a in argv if a not in VERBOSE]
    _check_config(argv)
    sys.argv[1:] = argv + run_folder_overrides(argv)
    signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        _main()
    except (KeyboardInterrupt, Terminated) as exc:  # before or after a job (Hydra's own set-up)
        if _verbose():
            raise
        print("interrupted", file=sys.stderr)
        sys.exit(130 if isinstance(exc, KeyboardInterrupt) else 143)


if __name__ == "__main__":
    main()
