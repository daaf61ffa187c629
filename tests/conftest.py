"""Shared fixtures: fixed seeds, small configs, and the shared real data (skipped when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "src" / "mbgen" / "conf"


def shared_data_dir() -> Path:
    return Path(os.environ.get("MBGEN_DATA", REPO / ".." / "shared" / "data")).resolve()


@pytest.fixture
def shared_data() -> Path:
    d = shared_data_dir()
    if not (d / "README.md").exists():
        pytest.skip(f"real data not found at {d} (set MBGEN_DATA or place ../shared/data beside the repo)")
    return d


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def compose(overrides: list[str] | None = None, work_dir: Path | None = None):
    """The Hydra config as the CLI would build it, without running Hydra's app (for tests)."""
    from hydra import compose as hcompose
    from hydra import initialize_config_dir

    work = str(work_dir or REPO)
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = hcompose(config_name="config", overrides=list(overrides or []), return_hydra_config=True)
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf, open_dict

    # `hydra:runtime.cwd` is only set inside a Hydra app; tests pin it to their own folder
    with open_dict(cfg):
        cfg.hydra.runtime.cwd = work
        cfg.hydra.runtime.output_dir = work
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    OmegaConf.resolve(cfg)
    OmegaConf.set_struct(cfg, True)
    return cfg


@pytest.fixture
def make_cfg(tmp_path):
    def _make(*overrides: str):
        return compose([*overrides, "tracking.enabled=false", "progress=false"], work_dir=tmp_path)

    return _make
