"""Shared fixtures: fixed seeds, small configs, and the shared real data (skipped when absent)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from mbgen.workers import compile_cache_environment

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "src" / "mbgen" / "conf"

# JAX's compiled programs for this session go to a fresh folder of their own (read before JAX is
# imported; the `mbgen` runs the tests start use it too, as `compile_cache` lets an environment's
# folder win), with mbgen's settings, not into the user's ~/.cache/mbgen/jax
_COMPILE_CACHE = tempfile.TemporaryDirectory(prefix="mbgen-test-jax-cache-")
os.environ.update(compile_cache_environment(_COMPILE_CACHE.name))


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
    """The config as the CLI builds it (mbgen.config.compose), with paths.work_dir pinned."""
    from mbgen.config import compose as mbgen_compose

    return mbgen_compose(list(overrides or []), work_dir=work_dir or REPO)


@pytest.fixture
def make_cfg(tmp_path):
    def _make(*overrides: str):
        return compose([*overrides, "tracking.enabled=false", "progress=false"], work_dir=tmp_path)

    return _make
