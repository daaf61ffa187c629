"""The evaluate stage on a hand-built run folder (earlier stages faked through the real manifest)."""

import json
import sys
from pathlib import Path

import pandas as pd
import pytest
from mbgen.config import compose

from mbgen import pipeline
from mbgen.bench import bench_avatars
from mbgen.features import FEATURES
from mbgen.metaball import AvatarSet

CONF = Path(__file__).resolve().parents[1] / "src" / "mbgen" / "conf"


def fake_serialize(cfg, ctx):
    parents = bench_avatars(12, n=8, rng=0)
    parents.units = "mm"
    parents.save(ctx.stage_dir / "avatars.npz")
    return {"grains": 12.0}


def fake_generate(cfg, ctx):
    bench_avatars(16, n=8, rng=1).save(ctx.stage_dir / "clones.npz")
    return {"clones": 16.0}


class Recorder:
    def __init__(self):
        self.metrics, self.artifacts = {}, []

    def log_metrics(self, metrics, step=None):
        self.metrics.update(metrics)

    def log_artifact(self, path, subdir=None):
        self.artifacts.append(Path(path))


@pytest.fixture
def cfg():
    return compose([
        "progress=false",
        "evaluate.workers=1",
        "evaluate.resolution=24",
        "evaluate.directions=32",
        "evaluate.refine_evals=12",
        "evaluate.baselines.count=16",
        "evaluate.plots.formats=[png]",
    ])


def test_evaluate_stage_writes_table_features_plots_and_metrics(cfg, tmp_path, monkeypatch):
    me = sys.modules[__name__].__name__
    monkeypatch.setitem(pipeline.STAGES, "serialize", (f"{me}:fake_serialize", ()))
    monkeypatch.setitem(pipeline.STAGES, "generate", (f"{me}:fake_generate", ()))
    with pytest.raises(FileNotFoundError, match="stage 'serialize' has not finished"):
        pipeline.run_stage(cfg, tmp_path, "evaluate")
    pipeline.run_stage(cfg, tmp_path, "serialize")
    pipeline.run_stage(cfg, tmp_path, "generate")
    rec = Recorder()
    head = pipeline.run_stage(cfg, tmp_path, "evaluate", tracker=rec)

    out = tmp_path / "evaluate"
    manifest = json.loads((out / "DONE.json").read_text())
    for name in ("comparison.md", "comparison.csv", "features_parents.csv", "features_clones.csv",
                 "features_gaussian.csv", "features_jitter.csv", "novelty.json", "densities_clones.png"):
        assert name in manifest["files"], name
    parents = pd.read_csv(out / "features_parents.csv", index_col=0)
    assert list(parents.columns) == list(FEATURES) and len(parents) == 12
    assert parents["phi"].between(0.5, 1.0).all()
    table = pd.read_csv(out / "comparison.csv", index_col=[0, 1])
    assert set(table.index.get_level_values(0)) == {"clones", "gaussian", "jitter"}
    md = (out / "comparison.md").read_text()
    assert "clones mean err %" in md and "jitter KS" in md and "| V (mm³) |" in md

    # metric names: the tracker sees them prefixed with the stage, e.g. evaluate/phi/mean_err
    for feat in FEATURES:
        for stat in ("mean_err", "std_err", "ks", "ks_p", "w1"):
            assert f"evaluate/{feat}/{stat}" in rec.metrics
            assert f"evaluate/gaussian/{feat}/{stat}" in rec.metrics
    assert rec.metrics["evaluate/phi/mean_err"] == pytest.approx(table.loc[("clones", "phi"), "mean_err"])
    assert "evaluate/jitter/novelty/descriptor_copy_rate" in rec.metrics
    assert out / "comparison.md" in rec.artifacts
    assert head["n_parents"] == 12 and 0.0 <= head["novelty/descriptor_copy_rate"] <= 1.0
    # headline numbers are returned (the pipeline logs them), not logged twice
    assert "evaluate/novelty/descriptor_copy_rate" not in rec.metrics
    # the summary shows the table
    summary = pipeline.write_summary(tmp_path, {"evaluate": head}).read_text()
    assert "Parents vs clones" in summary and "clones mean err %" in summary


def test_evaluate_refuses_a_parent_that_cannot_be_measured(cfg, tmp_path, monkeypatch):
    me = sys.modules[__name__].__name__
    monkeypatch.setitem(pipeline.STAGES, "serialize", (f"{me}:fake_broken_parent", ()))
    monkeypatch.setitem(pipeline.STAGES, "generate", (f"{me}:fake_generate", ()))
    pipeline.run_stage(cfg, tmp_path, "serialize")
    pipeline.run_stage(cfg, tmp_path, "generate")
    with pytest.raises(ValueError, match="parent 'avatar_00003' cannot be measured"):
        pipeline.run_stage(cfg, tmp_path, "evaluate")
    assert not (tmp_path / "evaluate" / "DONE.json").exists()


def fake_broken_parent(cfg, ctx):
    parents = bench_avatars(6, n=8, rng=0)
    parents.k[3] = 0.0  # an empty solid
    parents.save(ctx.stage_dir / "avatars.npz")
    return {}


def test_evaluate_refuses_empty_clone_file(cfg, tmp_path, monkeypatch):
    me = sys.modules[__name__].__name__
    monkeypatch.setitem(pipeline.STAGES, "serialize", (f"{me}:fake_serialize", ()))
    monkeypatch.setitem(pipeline.STAGES, "generate", (f"{me}:fake_empty", ()))
    pipeline.run_stage(cfg, tmp_path, "serialize")
    pipeline.run_stage(cfg, tmp_path, "generate")
    with pytest.raises(ValueError, match="clones.npz: no clones"):
        pipeline.run_stage(cfg, tmp_path, "evaluate")
    assert not (tmp_path / "evaluate" / "DONE.json").exists()
    assert not (tmp_path / "evaluate" / "comparison.md").exists()


def fake_empty(cfg, ctx):
    import numpy as np

    AvatarSet(k=np.zeros((0, 8)), centers=np.zeros((0, 8, 3))).save(ctx.stage_dir / "clones.npz")
    return {}


def test_sharded_evaluate_merges_to_the_unsharded_tables_and_resumes(cfg, tmp_path, monkeypatch):
    # evaluate.num_shards=2: each shard measures its chunks of clones into evaluate/parts/ and
    # leaves no manifest; the plain run then measures no clone again and writes the same tables
    # as a run without shards
    me = sys.modules[__name__].__name__
    monkeypatch.setitem(pipeline.STAGES, "serialize", (f"{me}:fake_serialize", ()))
    monkeypatch.setitem(pipeline.STAGES, "generate", (f"{me}:fake_generate", ()))
    plain_dir, sharded_dir = tmp_path / "plain", tmp_path / "sharded"
    chunked = compose(chunked_overrides())
    for run_dir in (plain_dir, sharded_dir):
        pipeline.run_stage(chunked, run_dir, "serialize")
        pipeline.run_stage(chunked, run_dir, "generate")
    pipeline.run_stage(chunked, plain_dir, "evaluate")

    from mbgen.stages import evaluate as stage

    measured = []
    real, real_alongside = stage.shape_features_many, stage.shape_features_alongside

    def counting(items, **kw):
        measured.append(len(items))
        return real(items, **kw)

    def counting_alongside(items, alongside, **kw):
        # the items `alongside` returns are measured in the same call
        count = [len(items)]

        def counted():
            got = alongside()
            count[0] += len(got)
            return got

        result = real_alongside(items, counted if alongside is not None else None, **kw)
        measured.append(count[0])
        return result

    monkeypatch.setattr(stage, "shape_features_many", counting)
    monkeypatch.setattr(stage, "shape_features_alongside", counting_alongside)
    for shard in (0, 1):
        cfg_s = compose([*chunked_overrides(), f"evaluate.shard={shard}", "evaluate.num_shards=2"])
        head = pipeline.run_stage(cfg_s, sharded_dir, "evaluate")
        assert head["clones"] == 16
        assert not (sharded_dir / "evaluate" / "DONE.json").exists()
        assert not (sharded_dir / "evaluate" / "comparison.md").exists()
    # 16 clones in chunks of 5: [0, 5), [5, 10), [10, 15), [15, 16); shard 0 has 1st and 3rd
    assert measured == [5, 5, 5, 1]
    parts = sorted(p.name for p in (sharded_dir / "evaluate" / "parts").iterdir())
    assert parts == ["clones_0000000_0000005.csv", "clones_0000005_0000010.csv", "clones_0000010_0000015.csv",
                     "clones_0000015_0000016.csv"]
    measured.clear()
    pipeline.run_stage(chunked, sharded_dir, "evaluate")
    assert measured == [12 + 4 + 4]  # parents and the two baselines only: every clone chunk was read back
    for name in ("features_clones.csv", "features_parents.csv", "comparison.csv"):
        a = pd.read_csv(plain_dir / "evaluate" / name, index_col=0)
        b = pd.read_csv(sharded_dir / "evaluate" / name, index_col=0)
        pd.testing.assert_frame_equal(a, b)
    assert (sharded_dir / "evaluate" / "DONE.json").exists()

    # a damaged chunk (an interruption mid-write leaves none, but a file edited by hand) is measured again
    part = sharded_dir / "evaluate" / "parts" / "clones_0000005_0000010.csv"
    part.write_text("# fingerprint 0\n")
    measured.clear()
    pipeline.run_stage(chunked, sharded_dir, "evaluate")
    assert measured == [12 + 4 + 4 + 5]


def chunked_overrides():
    return ["progress=false", "evaluate.workers=1", "evaluate.resolution=24", "evaluate.directions=32",
            "evaluate.refine_evals=12", "evaluate.baselines.count=4", "evaluate.plots.formats=[]",
            "evaluate.chunk=5"]


@pytest.mark.slow  # two spawned processes, twice the stage: ~40-80 s on 2 cores
def test_evaluate_with_two_workers_gives_the_one_worker_tables_and_every_figure(cfg, tmp_path, monkeypatch):
    """evaluate.workers=2: the baselines are drawn while a spawned worker measures the clones, and
    the baselines' figures are drawn in a spawned process during novelty; the same tables and the
    same three figures as one worker."""
    me = sys.modules[__name__].__name__
    monkeypatch.setitem(pipeline.STAGES, "serialize", (f"{me}:fake_serialize", ()))
    monkeypatch.setitem(pipeline.STAGES, "generate", (f"{me}:fake_generate", ()))
    two = compose(["progress=false", "evaluate.workers=2", "evaluate.resolution=24", "evaluate.directions=32",
                   "evaluate.refine_evals=12", "evaluate.baselines.count=16", "evaluate.plots.formats=[png]"])
    for run_dir, c in ((tmp_path / "one", cfg), (tmp_path / "two", two)):
        for stage in ("serialize", "generate", "evaluate"):
            pipeline.run_stage(c, run_dir, stage)
    for name in ("features_parents.csv", "features_clones.csv", "features_gaussian.csv", "features_jitter.csv",
                 "comparison.csv", "novelty_clones.csv", "novelty_gaussian.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "one" / "evaluate" / name, index_col=0),
                                      pd.read_csv(tmp_path / "two" / "evaluate" / name, index_col=0))
    files = json.loads((tmp_path / "two" / "evaluate" / "DONE.json").read_text())["files"]
    for name in ("clones", "gaussian", "jitter"):
        png = tmp_path / "two" / "evaluate" / f"densities_{name}.png"
        assert f"densities_{name}.png" in files and png.read_bytes() == (tmp_path / "one" / "evaluate" / png.name).read_bytes()
