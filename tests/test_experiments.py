"""conf/experiment/*.yaml: every point of every study's sweep composes, and one point of each runs end to end.

The sweep is expanded as `mbgen -m experiment=X` expands it: the file's `hydra.sweeper.params`
parsed by Hydra's override parser and crossed by its basic sweeper.
"""

import os
import subprocess
import sys

import pytest
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

from conftest import CONF, compose
from mbgen.config import validate

EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))


def sweep_points(name: str) -> list[list[str]]:
    """The overrides of each job of `mbgen -m experiment=<name>`, in the sweeper's order."""
    params = OmegaConf.load(CONF / "experiment" / f"{name}.yaml").hydra.sweeper.params
    # the basic sweeper builds "key=value" from each entry in the same way
    overrides = OverridesParser.create().parse_overrides([f"{k}={v}" for k, v in params.items()])
    (batch,) = BasicSweeper.split_arguments(overrides, max_batch_size=None)
    return batch


POINTS = [(name, point) for name in EXPERIMENTS for point in sweep_points(name)]


def test_every_experiment_sweeps_something():
    assert EXPERIMENTS, f"no experiment files under {CONF / 'experiment'}"
    for name in EXPERIMENTS:
        assert len(sweep_points(name)) >= 2, f"conf/experiment/{name}.yaml: hydra.sweeper.params sweeps nothing"


@pytest.mark.slow
@pytest.mark.parametrize("name, point", POINTS, ids=[f"{n}:{','.join(p)}" for n, p in POINTS])
def test_experiment_point_composes_and_validates(tmp_path, name, point):
    cfg = compose([f"experiment={name}", *point], work_dir=tmp_path)
    validate(cfg)  # the whole tree against the schema, as the CLI checks it before any stage runs
    assert cfg.tracking.tags.study == name
    # each swept value reached the config: a group choice names its file, a key holds its value
    for ov in OverridesParser.create().parse_overrides(point):
        key, value = ov.key_or_group, ov.value()
        if (CONF / key).is_dir():
            assert cfg[key].name == value, f"{name}: {key}={value} composed to {key}.name={cfg[key].name}"
        else:
            assert OmegaConf.select(cfg, key) == value, f"{name}: {key}={value} composed to {OmegaConf.select(cfg, key)}"


# one job made tiny: a few grains, a handful of optimiser steps, small meshes; the experiment's own
# settings (its data set, tags and swept keys) stay
TINY = [
    "data.count=4", "data.max_points=3000",
    "serializer.m=200", "serializer.n=12", "serializer.init_grid=10", "serializer.batch=4",
    "serializer.ga.population=8", "serializer.ga.generations=2", "serializer.gs.steps=5",
    "serializer.occupancy.enabled=false", "serializer.metrics.resolution=16", "serializer.metrics.iou_grid=16",
    "model.encoder=[64,32]", "model.decoder=[32,64]", "model.latent=8",
    "train.steps=20", "train.scan_steps=10", "train.checkpoint_every=0", "train.annealer.steps=10",
    "generate.count=10", "generate.mesh_resolution=16", "generate.validate.resolution=12", "generate.validate.coarse=8",
    "generate.targeted.count=2", "generate.targeted.max_candidates=20", "generate.targeted.batch=10",
    "evaluate.resolution=16", "evaluate.directions=16", "evaluate.refine_evals=5", "evaluate.scanlines=64",
    "evaluate.workers=1", "evaluate.plots.formats=[]",
    "prior_check.chains=1", "prior_check.warmup=20", "prior_check.samples=20", "prior_check.ppc.clones=4",
    "prior_check.ppc.resolution=16",
    "progress=false",
]


@pytest.fixture(scope="module")
def jax_cache(tmp_path_factory):
    """A compilation cache the dry runs share: with the sizes above (and 4 grains per serializer
    batch) they compile the same functions, and compiling is most of a tiny run's time."""
    return {"JAX_COMPILATION_CACHE_DIR": str(tmp_path_factory.mktemp("jax_cache")),
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}


@pytest.mark.slow
@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_dry_run(request, tmp_path, jax_cache, name):
    """`mbgen -m experiment=<name>` with its first sweep point pinned and every size shrunk."""
    point = sweep_points(name)[0]
    cfg = compose([f"experiment={name}", *point], work_dir=tmp_path)
    env = {**os.environ, **jax_cache}
    if cfg.data.source != "synthetic":
        # the run starts in tmp_path, where ../shared/data is not; skips when the real data is absent
        env["MBGEN_DATA"] = str(request.getfixturevalue("shared_data"))
    out = subprocess.run([sys.executable, "-m", "mbgen.cli", "-m", f"experiment={name}", *point, *TINY],
                         capture_output=True, text=True, cwd=tmp_path, env=env, timeout=1200)
    assert out.returncode == 0, f"{name} {point}:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    jobs = sorted((tmp_path / "outputs" / "multirun").glob("*/*/"))
    jobs = [j for j in jobs if j.name.isdigit()]
    assert len(jobs) == 1, f"{name}: expected one job folder, found {jobs}"
    summary = jobs[0] / "summary.md"
    assert summary.exists(), f"{name}: no {summary}"
    for stage in cfg.stages:
        assert (jobs[0] / stage).is_dir(), f"{name}: stage {stage} left no folder in {jobs[0]}"
    # tracked in the folder it started in, under the study's tag, one parent run with a child per stage
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name(cfg.tracking.experiment).experiment_id])
    parents = [r for r in runs if "stage" not in r.data.tags]
    assert [r.data.tags.get("study") for r in parents] == [name]
    assert sorted(r.data.tags["stage"] for r in runs if "stage" in r.data.tags) == sorted(cfg.stages)
