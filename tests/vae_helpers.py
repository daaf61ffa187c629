"""Synthetic avatars and a shrunk config for the VAE and generate tests."""

from pathlib import Path

import numpy as np
from mbgen.metaball import AvatarSet
from mbgen.pipeline import write_manifest

CONF = Path(__file__).resolve().parents[1] / "src" / "mbgen" / "conf"


def toy_avatars(N=32, n=8, seed=0) -> AvatarSet:
    """A low-dimensional family: control points on a shared direction set, scaled by random semi-axes and size."""
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 1, (n, 3))
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    axes = rng.uniform(0.3, 1.0, (N, 1, 3))
    size = rng.uniform(0.5, 1.5, (N, 1, 1))
    centers = base[None] * axes * size * 0.5
    k = np.broadcast_to(0.12 * size[..., 0] ** 2, (N, n)).copy()
    return AvatarSet(k=k, centers=centers, units="mm", source="toy")


SMALL = [
    "model.n_control=8",
    "model.encoder=[64,32]",
    "model.latent=8",
    "model.decoder=[32,64]",
    "train.steps=600",
    "train.batch_size=32",
    "train.learning_rate=1e-3",
    "train.scan_steps=100",
    "train.checkpoint_every=200",
    "train.annealer.steps=200",
    "train.augment.rotations=1",
    "progress=false",
    # the tests' toy sets are small; the tests of small_set set it themselves (test_config, test_generate)
    "small_set.max_parents=0",
]


def small_cfg(*extra):
    """The typed config (mbgen.config.AppConfig) with the small sizes above and `extra` overrides."""
    from mbgen.config import compose, validate

    return validate(compose([*SMALL, *extra]))


def fake_stage(run_dir: Path, stage: str, files: dict) -> None:
    """Mark an earlier stage as finished with the given files (what the pipeline would leave)."""
    d = Path(run_dir) / stage
    d.mkdir(parents=True, exist_ok=True)
    for name, writer in files.items():
        writer(d / name)
    write_manifest(run_dir, stage)
