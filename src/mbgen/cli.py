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


def main() -> None:
    """Console entry point. `mbgen STAGE args...` is short for `mbgen stages=[STAGE] args...`."""
    from mbgen.pipeline import STAGES

    if len(sys.argv) > 1 and sys.argv[1] in STAGES:
        sys.argv[1:2] = [f"stages=[{sys.argv[1]}]"]
    _main()


if __name__ == "__main__":
    main()
