import json
import subprocess
import sys

import numpy as np
import pytest
import toy_stages

from mbgen import pipeline
from mbgen.pipeline import StageNotImplemented, run_pipeline, run_stage, stage_done


@pytest.fixture
def test_stages(monkeypatch):
    toy_stages.register(monkeypatch)


def test_artefacts_pass_between_stages(test_stages, make_cfg, tmp_path):
    cfg = make_cfg("stages=[producer,consumer]", "seed=2")
    results = run_pipeline(cfg, tmp_path / "run")
    assert results["producer"]["count"] == 5 and results["consumer"]["sum"] == 10.0
    manifest = json.loads((tmp_path / "run" / "consumer" / "DONE.json").read_text())
    assert manifest["files"] == ["sum.txt"] and manifest["metrics"]["sum"] == 10.0
    assert "| consumer |" in (tmp_path / "run" / "summary.md").read_text()
    # a stage re-runs alone on an earlier run's artefacts
    (tmp_path / "run" / "consumer" / "sum.txt").unlink()
    run_stage(cfg, tmp_path / "run", "consumer")
    assert (tmp_path / "run" / "consumer" / "sum.txt").read_text() == "10"


def test_consumer_refuses_unfinished_producer(test_stages, make_cfg, tmp_path):
    cfg = make_cfg("stages=[consumer]")
    (tmp_path / "run" / "producer").mkdir(parents=True)
    np.save(tmp_path / "run" / "producer" / "numbers.npy", np.arange(3))
    with pytest.raises(FileNotFoundError, match="stage 'producer' has not finished"):
        run_pipeline(cfg, tmp_path / "run")


def test_failed_stage_leaves_no_manifest(test_stages, make_cfg, tmp_path):
    cfg = make_cfg("stages=[explode]")
    with pytest.raises(RuntimeError, match="interrupted"):
        run_pipeline(cfg, tmp_path / "run")
    assert not stage_done(tmp_path / "run", "explode")


def test_rerun_invalidates_old_manifest(test_stages, make_cfg, tmp_path):
    cfg = make_cfg("stages=[producer]")
    run_pipeline(cfg, tmp_path / "run")
    monkey = dict(pipeline.STAGES)
    monkey["producer"] = ("toy_stages:explode", ())
    pipeline.STAGES.update(monkey)
    with pytest.raises(RuntimeError):
        run_stage(cfg, tmp_path / "run", "producer")
    assert not stage_done(tmp_path / "run", "producer")


def test_not_implemented_stage_is_clear(test_stages, make_cfg, tmp_path):
    with pytest.raises(StageNotImplemented, match="stage 'missing' is not implemented yet"):
        run_pipeline(make_cfg("stages=[missing]"), tmp_path / "run")


def test_unknown_stage(make_cfg, tmp_path):
    with pytest.raises(ValueError, match="unknown stage 'nope'"):
        run_pipeline(make_cfg("stages=[nope]"), tmp_path / "run")


def test_default_config_composes(make_cfg):
    cfg = make_cfg()
    assert list(cfg.stages) == ["segment", "serialize", "train", "generate", "evaluate", "prior_check"]
    assert cfg.serializer.n == 40 and cfg.model.latent == 128


def test_unknown_key_fails_with_hydras_message(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "mbgen.cli", "no_such_key=1", "tracking.enabled=false"],
        capture_output=True, text=True, cwd=tmp_path, timeout=120,
    )
    assert out.returncode != 0
    # the schema (mbgen.config.AppConfig) names itself where an untyped config said "struct"
    assert "no_such_key" in out.stderr and "not in 'AppConfig'" in out.stderr
    assert not (tmp_path / "outputs").exists() or not any((tmp_path / "outputs").rglob("DONE.json"))


def test_stage_shorthand():
    from mbgen.cli import stage_shorthand

    stages = pipeline.STAGES
    assert stage_shorthand(["export", "format=vtk", "run_dir=/r", "seed=3", "data=cobble_20"], stages) == [
        "stages=[export]", "export.format=vtk", "run_dir=/r", "seed=3", "data=cobble_20"
    ]
    assert stage_shorthand(["serialize", "shard=1", "num_shards=4"], stages) == [
        "stages=[serialize]", "serializer.shard=1", "serializer.num_shards=4"
    ]
    assert stage_shorthand(["-m", "seed=1,2"], stages) == ["-m", "seed=1,2"]
