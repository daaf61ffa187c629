"""`mbgen`: resolve the Hydra config and run the listed stages; nothing else lives here."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

log = logging.getLogger("mbgen")


# an absolute path works the same for editable and regular installs
@hydra.main(version_base="1.3", config_path=str(Path(__file__).parent / "conf"), config_name="config")
def _main(cfg: DictConfig) -> None:
    from mbgen.pipeline import StageNotImplemented, run_pipeline

    run_dir = Path(cfg.run_dir) if cfg.run_dir else Path(HydraConfig.get().runtime.output_dir)
    try:
        run_pipeline(cfg, run_dir)
    except StageNotImplemented as exc:
        log.error("%s", exc)
        sys.exit(2)
    summary = run_dir / "summary.md"
    if summary.exists():
        print(summary.read_text())


# the config group that holds each stage's options
STAGE_GROUP = {"serialize": "serializer"}
TOP_LEVEL = {"stages", "run_dir", "seed", "progress", "experiment", "paths", "data", "segment", "serializer",
             "model", "train", "generate", "evaluate", "prior_check", "tracking", "export", "hydra"}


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


def main() -> None:
    """Console entry point (see `stage_shorthand` for `mbgen STAGE args...`)."""
    from mbgen.config import register_schema
    from mbgen.pipeline import STAGES

    register_schema()
    sys.argv[1:] = stage_shorthand(sys.argv[1:], STAGES)
    _main()


if __name__ == "__main__":
    main()
