"""Sweeps through Hydra's launchers, as a user types them (the launcher configs in conf/hydra/launcher/)."""

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from mbgen import pipeline
from mbgen.bench import bench_avatars
from mbgen.config import compose


def fake_serialize(cfg, ctx):
    bench_avatars(12, n=8, rng=0).save(ctx.stage_dir / "avatars.npz")
    return {"grains": 12.0}


def fake_generate(cfg, ctx):
    bench_avatars(12, n=8, rng=1).save(ctx.stage_dir / "clones.npz")
    return {"clones": 12.0}


def _evaluate_ready_run(run: Path, monkeypatch) -> None:
    """A run folder whose serialize and generate stages have finished (through the real manifests)."""
    me = __name__
    with monkeypatch.context() as m:
        m.setitem(pipeline.STAGES, "serialize", (f"{me}:fake_serialize", ()))
        m.setitem(pipeline.STAGES, "generate", (f"{me}:fake_generate", ()))
        cfg = compose(["progress=false", "tracking=off"])
        for stage in ("serialize", "generate"):
            pipeline.run_stage(cfg, run, stage)


# slow: seven Python processes (the CLI, two launcher jobs, two feature workers each) import JAX
# and mbgen; 5 min on the shared 2 cores at load 9 (1.5 min of CPU). The default suite keeps the
# pool-inside-a-loky-worker check below, which costs one job's share of that.
@pytest.mark.slow
def test_joblib_sweep_through_evaluate_with_feature_workers(tmp_path, monkeypatch):
    """Two evaluate jobs of the joblib launcher, each measuring features in its own worker pool.

    A job of that launcher runs in a loky worker process, where a plain spawned pool cannot start
    ("cannot find context for 'loky'"); the segment-only sweep of test_tracking never reaches a pool.
    """
    runs = [tmp_path / "run_a", tmp_path / "run_b"]
    for run in runs:
        _evaluate_ready_run(run, monkeypatch)
    # 48 avatars per job (12 parents, 12 clones, 2 baselines of 12): three chunks of 16, so the
    # pool of 2 workers really starts; the coarsest settings the features accept keep it short
    out = subprocess.run(
        [sys.executable, "-m", "mbgen.cli", "-m", "hydra/launcher=local_parallel", "stages=[evaluate]",
         f"run_dir={runs[0]},{runs[1]}", "evaluate.workers=2", "evaluate.resolution=12", "evaluate.directions=8",
         "evaluate.refine_evals=0", "evaluate.scanlines=16", "evaluate.plots.formats=[]", "tracking=off",
         "progress=false"],
        capture_output=True, text=True, cwd=tmp_path, timeout=600, check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    for run in runs:
        df = pd.read_csv(run / "evaluate" / "features_clones.csv", index_col="name")
        assert len(df) == 12 and df["phi"].between(0.5, 1.0).all(), run
        assert (run / "evaluate" / "comparison.md").exists()


def _features_in_pool(count):
    import multiprocessing as mp

    from mbgen.features import shape_features_many

    return mp.get_start_method(allow_none=True), shape_features_many(bench_avatars(count, n=8, rng=2), resolution=12, directions=8, refine_evals=0,
                               scanlines=16, workers=2)


def test_feature_pool_starts_inside_a_loky_worker():
    """The feature workers start inside a job of joblib's loky backend (what each joblib-launcher job is)."""
    from joblib import Parallel, delayed

    from mbgen.features import shape_features_many

    # n_jobs=2: with 1 joblib would run the call in this process
    ((method, df),) = Parallel(n_jobs=2, backend="loky")([delayed(_features_in_pool)(32)])
    assert method == "loky"
    serial = shape_features_many(bench_avatars(32, n=8, rng=2), resolution=12, directions=8, refine_evals=0, scanlines=16)
    pd.testing.assert_frame_equal(df, serial)


def _grains_run(run: Path) -> None:
    """A run folder whose segment stage has finished: four ellipsoid-like grains."""
    import numpy as np
    import trimesh

    from mbgen.io.grains import Grain, GrainSet

    grains = []
    for i, a in enumerate([(1.0, 0.8, 0.6), (1.2, 1.0, 0.7), (0.9, 0.9, 0.9), (1.3, 0.7, 0.6)]):
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(a)
        grains.append(Grain(name=f"g{i}", points=np.asarray(mesh.vertices), normals=np.asarray(mesh.vertex_normals),
                            mesh=mesh, units="mm"))
    (run / "segment").mkdir(parents=True)
    GrainSet(grains=grains, source="test", units="mm").save(run / "segment" / "grains.npz")
    pipeline.write_manifest(run, "segment")


# batch=1: each grain is fitted alone in both runs, so a shard's kernels are the unsharded run's
_TINY_SERIALIZE = ["serializer.n=6", "serializer.m=150", "serializer.batch=1", "serializer.ga.population=8",
                   "serializer.ga.generations=4", "serializer.gs.steps=60", "serializer.metrics.resolution=24",
                   "serializer.metrics.iou_grid=32", "tracking=off", "progress=false"]


def _mbgen(args, cwd):
    out = subprocess.run([sys.executable, "-m", "mbgen.cli", *args], capture_output=True, text=True, cwd=cwd,
                         timeout=900, check=False)
    assert out.returncode == 0, out.stderr[-3000:]


# slow: five mbgen processes, each importing JAX and compiling the fit (17 min on the shared 2 cores
# at load 11; 1.5 min of CPU)
@pytest.mark.slow
def test_sharded_serialize_through_submitit_then_merged_equals_unsharded(tmp_path):
    """The README's cluster recipe on one machine: the shards as submitit jobs, then the plain merge."""
    import numpy as np

    from mbgen.metaball import AvatarSet

    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="the cluster extra is not installed")
    sharded, plain = tmp_path / "sharded", tmp_path / "plain"
    _grains_run(sharded)
    _grains_run(plain)
    _mbgen(["-m", "hydra/launcher=submitit_local", "stages=[serialize]", f"run_dir={sharded}",
            "serializer.num_shards=2", "serializer.shard=0,1", *_TINY_SERIALIZE], tmp_path)
    shards = sorted((sharded / "serialize").glob("avatars_shard*of002.npz"))
    assert [p.name for p in shards] == ["avatars_shard000of002.npz", "avatars_shard001of002.npz"]
    assert not pipeline.stage_done(sharded, "serialize")  # shards leave the stage unfinished
    _mbgen(["stages=[serialize]", f"run_dir={sharded}", *_TINY_SERIALIZE], tmp_path)  # the merge
    _mbgen(["stages=[serialize]", f"run_dir={plain}", *_TINY_SERIALIZE], tmp_path)
    assert pipeline.stage_done(sharded, "serialize")
    merged = AvatarSet.load(sharded / "serialize" / "avatars.npz")
    whole = AvatarSet.load(plain / "serialize" / "avatars.npz")
    assert merged.names == whole.names and len(merged) == 4
    np.testing.assert_array_equal(merged.k, whole.k)
    np.testing.assert_array_equal(merged.centers, whole.centers)
