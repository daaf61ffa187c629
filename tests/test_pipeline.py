import hashlib
import json

import numpy as np
import pytest
import toy_stages

from mbgen import pipeline
from mbgen.config import validate
from mbgen.pipeline import (
    NotFinished,
    StaleStage,
    load_manifest,
    run_pipeline,
    run_stage,
    stage_done,
    write_manifest,
)


@pytest.fixture
def cfg_of(monkeypatch, make_cfg):
    toy_stages.register(monkeypatch)
    return lambda *overrides: validate(make_cfg(*overrides))


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_artefacts_pass_between_stages(cfg_of, tmp_path):
    cfg = cfg_of("stages=[producer,consumer]", "seed=2")
    run = tmp_path / "run"
    results = run_pipeline(cfg, run)
    assert results["producer"]["count"] == 5 and results["consumer"]["sum"] == 10.0
    manifest = json.loads((run / "consumer" / "DONE.json").read_text())
    # what the stage wrote and what it read, each with its content's fingerprint
    assert manifest["files"] == {"sum.txt": _sha(run / "consumer" / "sum.txt")}
    assert manifest["inputs"] == {"producer": {"numbers.npy": _sha(run / "producer" / "numbers.npy")}}
    assert manifest["metrics"]["sum"] == 10.0 and manifest["stage"] == "consumer"
    assert "| consumer |" in (run / "summary.md").read_text()
    # a stage re-runs alone on an earlier run's artefacts
    run_stage(cfg, run, "consumer")
    assert (run / "consumer" / "sum.txt").read_text() == "10"


def test_consumer_refuses_unfinished_producer(cfg_of, tmp_path):
    (tmp_path / "run" / "producer").mkdir(parents=True)
    np.save(tmp_path / "run" / "producer" / "numbers.npy", np.arange(3))
    with pytest.raises(FileNotFoundError, match=r"stage 'producer' has not finished.*mbgen stages=\[producer,consumer\]"):
        run_pipeline(cfg_of("stages=[consumer]"), tmp_path / "run")
    assert not (tmp_path / "run" / "consumer").exists()


def test_failed_stage_leaves_no_manifest(cfg_of, tmp_path):
    with pytest.raises(RuntimeError, match="interrupted"):
        run_pipeline(cfg_of("stages=[explode]"), tmp_path / "run")
    assert not stage_done(tmp_path / "run", "explode")


def test_failed_rerun_keeps_the_manifest_but_not_for_changed_files(cfg_of, tmp_path, monkeypatch):
    run = tmp_path / "run"
    cfg = cfg_of("stages=[producer]")
    run_pipeline(cfg, run)
    # a rerun that fails before it writes anything: the finished stage stays finished
    monkeypatch.setitem(pipeline.STAGES, "producer", ("toy_stages:explode", ()))
    with pytest.raises(RuntimeError):
        run_stage(cfg, run, "producer")
    assert stage_done(run, "producer")
    # one that overwrote a file: the manifest stays, but no longer vouches for the stage
    monkeypatch.setitem(pipeline.STAGES, "producer", ("toy_stages:overwrite_then_fail", ()))
    with pytest.raises(RuntimeError):
        run_stage(cfg, run, "producer")
    assert (run / "producer" / "DONE.json").exists() and not stage_done(run, "producer")
    with pytest.raises(NotFinished, match=r"producer/numbers.npy: changed since stage 'producer' finished"):
        load_manifest(run, "producer")


@pytest.mark.parametrize("text, why", [
    ("garbage", "not a readable manifest"),
    ("{}", "manifest version None"),
    ('{"stage": "producer"}', "manifest version None"),
    ('{"version": 1, "stage": "consumer", "files": {}, "inputs": {}, "metrics": {}}', "manifest of stage 'consumer'"),
    ('{"version": 1, "stage": "producer", "files": ["numbers.npy"], "inputs": {}, "metrics": {}}', "'files' is missing"),
    ('{"version": 1, "stage": "producer", "files": {"numbers.npy": "abc"}, "inputs": {}, "metrics": {}}', "sha256"),
    ('{"version": 1, "stage": "producer", "files": {"gone.npy": "%s"}, "inputs": {}, "metrics": {}}' % ("0" * 64),
     "gone.npy: listed in"),
])
def test_bad_manifest_is_not_finished(cfg_of, tmp_path, text, why):
    run = tmp_path / "run"
    run_pipeline(cfg_of("stages=[producer]"), run)
    (run / "producer" / "DONE.json").write_text(text)
    assert not stage_done(run, "producer")
    with pytest.raises(NotFinished, match="DONE.json|gone.npy") as err:
        load_manifest(run, "producer")
    assert why in str(err.value) and "counts as not finished" in str(err.value)
    with pytest.raises(FileNotFoundError, match=why.replace("(", r"\(").replace("[", r"\[")):
        run_pipeline(cfg_of("stages=[consumer]"), run)


def test_stale_stages_are_refused_or_rerun(cfg_of, tmp_path):
    run = tmp_path / "run"
    run_pipeline(cfg_of("stages=[producer,consumer,reporter]", "seed=1"), run)
    # the first stage again, with other settings: consumer read the old numbers
    run_pipeline(cfg_of("stages=[producer]", "seed=4"), run)
    assert stage_done(run, "consumer")  # its own files are intact; its inputs are not
    before = (run / "reporter" / "report.txt").read_text()
    # reporter reads consumer alone: the change two stages up is found through the chain
    with pytest.raises(StaleStage, match=r"'consumer' is out of date: it read producer/numbers.npy") as err:
        run_pipeline(cfg_of("stages=[reporter]"), run)
    assert f"mbgen stages=[consumer,reporter] run_dir={run}" in str(err.value)
    assert (run / "reporter" / "report.txt").read_text() == before
    # reading the stale stage directly is refused too
    ctx = pipeline.StageContext(run_dir=run, stage="reporter")
    with pytest.raises(StaleStage):
        ctx.artefact("consumer", "sum.txt")
    results = run_pipeline(cfg_of("stages=[reporter]", "on_stale=rerun"), run)
    assert list(results) == ["consumer", "reporter"]
    assert (run / "reporter" / "report.txt").read_text() == f"sum {sum(range(7))}"


def test_stage_made_stale_by_an_earlier_stage_of_the_same_run(cfg_of, tmp_path):
    run = tmp_path / "run"
    run_pipeline(cfg_of("stages=[producer,consumer,reporter]", "seed=1"), run)
    # producer is rerun first, then reporter would read the consumer made from the old numbers
    with pytest.raises(StaleStage, match="consumer"):
        run_pipeline(cfg_of("stages=[producer,reporter]", "seed=2"), run)
    results = run_pipeline(cfg_of("stages=[producer,reporter]", "seed=3", "on_stale=rerun"), run)
    assert list(results) == ["producer", "consumer", "reporter"]
    assert (run / "reporter" / "report.txt").read_text() == f"sum {sum(range(6))}"


def test_write_manifest_marks_a_hand_made_stage(tmp_path):
    (tmp_path / "producer").mkdir()
    np.save(tmp_path / "producer" / "numbers.npy", np.arange(3))
    write_manifest(tmp_path, "producer", metrics={"count": 3})
    assert load_manifest(tmp_path, "producer")["metrics"] == {"count": 3.0}


def test_unknown_stage(cfg_of, tmp_path):
    with pytest.raises(ValueError, match="unknown stage 'nope'"):
        run_pipeline(cfg_of("stages=[nope]"), tmp_path / "run")


def test_default_config_composes(make_cfg):
    cfg = make_cfg()
    assert list(cfg.stages) == ["segment", "serialize", "train", "generate", "evaluate", "prior_check"]
    assert cfg.serializer.n == 40 and cfg.model.latent == 128 and cfg.on_stale == "fail"



def test_stage_shorthand():
    from mbgen.cli import stage_shorthand

    stages = pipeline.STAGES
    assert stage_shorthand(["export", "format=vtk", "run_dir=/r", "seed=3", "data=cobble_20", "on_stale=rerun"], stages) == [
        "stages=[export]", "export.format=vtk", "run_dir=/r", "seed=3", "data=cobble_20", "on_stale=rerun"
    ]
    assert stage_shorthand(["serialize", "shard=1", "num_shards=4"], stages) == [
        "stages=[serialize]", "serializer.shard=1", "serializer.num_shards=4"
    ]
    assert stage_shorthand(["-m", "seed=1,2"], stages) == ["-m", "seed=1,2"]
    # every top-level key of the config stays top-level
    assert stage_shorthand(["evaluate", "compile_cache=null", "workers=1"], stages) == [
        "stages=[evaluate]", "compile_cache=null", "evaluate.workers=1"]
