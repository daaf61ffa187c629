import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import toy_stages

from conftest import compose
from mbgen.config import validate
from mbgen.pipeline import run_pipeline
from mbgen.tracking import StoreError, check_reachable, code_commit, flatten


def _tracked_cfg(tmp_path, *overrides):
    return validate(compose(["stages=[producer,consumer]", "progress=false", "seed=1", *overrides], work_dir=tmp_path))


def _read_back(uri, experiment="mbgen"):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = {r.data.tags["stage"]: r for r in runs if "mlflow.parentRunId" in r.data.tags}
    return client, parents, children


def _check_runs(client, parents, children):
    (parent,) = parents
    assert parent.info.status == "FINISHED"
    assert parent.data.params["seed"] == "1" and parent.data.params["serializer.n"] == "40"
    assert parent.data.tags["data"] == "default"
    # the code's commit, though the run's folder (tmp_path) is no repository
    assert parent.data.tags["git_commit"] == code_commit() and parent.data.tags["work_dir_commit"] == "unknown"
    assert set(children) == {"producer", "consumer"}
    for child in children.values():
        assert child.data.tags["mlflow.parentRunId"] == parent.info.run_id
    assert children["consumer"].data.metrics["consumer/sum"] == 6.0
    curve = client.get_metric_history(children["producer"].info.run_id, "producer/loss")
    assert [m.step for m in curve] == [0, 1, 2] and curve[-1].value == pytest.approx(1 / 3)
    top = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"config.yaml", "summary.md"} <= top
    assert [a.path for a in client.list_artifacts(children["consumer"].info.run_id, "consumer")] == ["consumer/sum.txt"]


def test_embedded_store(monkeypatch, tmp_path):
    toy_stages.register(monkeypatch)
    cfg = _tracked_cfg(tmp_path)
    run_pipeline(cfg, tmp_path / "run")
    assert (tmp_path / "mlflow.db").exists()
    _check_runs(*_read_back(f"sqlite:///{tmp_path / 'mlflow.db'}"))


def test_corrupt_store_names_the_file(monkeypatch, tmp_path):
    toy_stages.register(monkeypatch)
    (tmp_path / "mlflow.db").write_bytes(b"not a database" * 100)
    with pytest.raises(StoreError, match=r"mlflow.db: not a readable MLflow store \(file is not a database\); move it away"):
        run_pipeline(_tracked_cfg(tmp_path), tmp_path / "run")
    assert not (tmp_path / "run" / "producer").exists()


def test_interrupted_runs_are_marked_killed(monkeypatch, tmp_path):
    toy_stages.register(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(_tracked_cfg(tmp_path, "stages=[producer,interrupt]"), tmp_path / "run")
    client, (parent,), children = _read_back(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert parent.info.status == "KILLED" and children["interrupt"].info.status == "KILLED"
    assert children["producer"].info.status == "FINISHED"


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mlflow_server(tmp_path):
    exe = Path(sys.executable).with_name("mlflow")
    if not exe.exists():
        exe = shutil.which("mlflow")
    port = _free_port()
    proc = subprocess.Popen(
        [str(exe), "server", "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
         "--backend-store-uri", f"sqlite:///{tmp_path / 'server.db'}",
         "--artifacts-destination", str(tmp_path / "server-artifacts")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    uri = f"http://127.0.0.1:{port}"
    try:
        for _ in range(240):
            try:
                urllib.request.urlopen(uri + "/health", timeout=1)
                break
            except OSError:
                if proc.poll() is not None:
                    pytest.fail("mlflow server exited at start")
                time.sleep(0.5)
        else:
            pytest.fail("mlflow server did not answer within 120 s")
        yield uri
    finally:
        # the server's workers are in its session; on a busy machine they may not stop in time
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_remote_server_over_http(monkeypatch, tmp_path, mlflow_server):
    toy_stages.register(monkeypatch)
    cfg = _tracked_cfg(tmp_path, f"tracking.uri={mlflow_server}")
    run_pipeline(cfg, tmp_path / "run")
    assert not (tmp_path / "mlflow.db").exists()
    _check_runs(*_read_back(mlflow_server))
    assert any((tmp_path / "server-artifacts").rglob("sum.txt"))


def test_unreachable_server_fails_at_start(monkeypatch, tmp_path):
    toy_stages.register(monkeypatch)
    cfg = _tracked_cfg(tmp_path, f"tracking.uri=http://127.0.0.1:{_free_port()}", "tracking.connect_timeout=2")
    t0 = time.time()
    with pytest.raises(ConnectionError, match="unreachable"):
        run_pipeline(cfg, tmp_path / "run")
    assert time.time() - t0 < 30
    assert not (tmp_path / "run" / "producer").exists()


def test_unreachable_server_falls_back_when_asked(monkeypatch, tmp_path, caplog):
    toy_stages.register(monkeypatch)
    cfg = _tracked_cfg(
        tmp_path, f"tracking.uri=http://127.0.0.1:{_free_port()}", "tracking.connect_timeout=2",
        "tracking.fallback_to_local=true",
    )
    run_pipeline(cfg, tmp_path / "run")
    assert "falling back to the local store" in caplog.text
    _check_runs(*_read_back(f"sqlite:///{tmp_path / 'mlflow.db'}"))


def test_tracking_off_writes_no_store(monkeypatch, tmp_path):
    toy_stages.register(monkeypatch)
    run_pipeline(_tracked_cfg(tmp_path, "tracking.enabled=false"), tmp_path / "run")
    assert not (tmp_path / "mlflow.db").exists()


def test_flatten_and_reachability():
    assert flatten({"a": {"b": 1, "c": {"d": [1, 2]}}, "e": "x"}) == {"a.b": "1", "a.c.d": "[1, 2]", "e": "x"}
    check_reachable("sqlite:///nowhere.db", 1.0)  # local stores need no check


def test_parallel_multirun_makes_two_tracked_runs(tmp_path):
    """A 2-point sweep through the joblib launcher, as a user types it, gives two parent runs."""
    out = subprocess.run(
        [sys.executable, "-m", "mbgen.cli", "-m", "hydra/launcher=local_parallel", "stages=[segment]",
         "data.count=2", "seed=1,2", "progress=false"],
        capture_output=True, text=True, cwd=tmp_path, timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    client, parents, children = _read_back(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert sorted(p.data.params["seed"] for p in parents) == ["1", "2"]
    assert len({p.data.tags["sweep_id"] for p in parents}) == 1
    assert sorted(p.data.tags["sweep_job"] for p in parents) == ["0", "1"]
    runs = client.search_runs([parents[0].info.experiment_id], filter_string="tags.stage = 'segment'")
    assert len(runs) == 2 and all(r.data.metrics["segment/grains"] == 2.0 for r in runs)


def test_parent_carries_the_headline_and_children_their_stage(monkeypatch, tmp_path):
    toy_stages.register(monkeypatch)
    cfg = _tracked_cfg(tmp_path, "stages=[producer,headliner]", "tracking.study=toy",
                       "tracking.headline=[headliner/*/mean_err,producer/count]")
    run_pipeline(cfg, tmp_path / "run")
    client, (parent,), children = _read_back(f"sqlite:///{tmp_path / 'mlflow.db'}")
    # named from the overrides (none outside Hydra): "default"; the study tag set without `+`
    assert parent.info.run_name == "default" and parent.data.tags["study"] == "toy"
    # the headline, under the children's names; `*` stays within one part (no baseline), no curves
    assert parent.data.metrics == {"headliner/phi/mean_err": 0.25, "producer/count": 4.0}
    assert parent.data.tags["headliner/verdict"] == "pass"
    head = children["headliner"]
    assert head.info.run_name == "headliner" and head.data.tags["study"] == "toy" and head.data.tags["verdict"] == "pass"
    assert head.data.params == {"seed": "1"}
    # a metric the stage logged and returned is logged once; one only returned is logged by the pipeline
    assert len(client.get_metric_history(head.info.run_id, "headliner/phi/mean_err")) == 1
    assert head.data.metrics["headliner/extra"] == 3.0
    assert [m.value for m in client.get_metric_history(head.info.run_id, "headliner/curve")] == [0.0, 1.0]
    # the same headline in the run folder, for sweep summaries
    record = json.loads((tmp_path / "run" / "headline.json").read_text())
    assert record["complete"] and record["metrics"] == parent.data.metrics
    assert record["run"]["run_id"] == parent.info.run_id


def test_stage_params_are_the_stage_groups(make_cfg):
    from mbgen.config import to_dict
    from mbgen.pipeline import stage_params

    plain = to_dict(validate(make_cfg("train.steps=7")))
    params = stage_params(plain, "train")
    assert params["train.steps"] == "7" and "model.latent" in params and params["seed"] == "0"
    assert not any(k.startswith(("serializer.", "data.")) for k in params)
    assert "data.name" in stage_params(plain, "segment") and "serializer.n" in stage_params(plain, "serialize")


def test_run_name_and_study(monkeypatch):
    import mbgen.tracking as T

    assert T.matches("evaluate/phi/ks", ["evaluate/*/ks"]) and not T.matches("evaluate/gaussian/phi/ks", ["evaluate/*/ks"])
    assert T.matches("train/seconds", ["*/seconds"]) and not T.matches("train/seconds_x", ["*/seconds"])
    monkeypatch.setattr(T, "_hydra_overrides", lambda: ["data=ottawa_10", "train.beta=0.5", "run_dir=R",
                                                          "progress=false", "tracking.study=s", "hydra/launcher=x"])
    assert T.run_name({}) == "data=ottawa_10,train.beta=0.5"
    assert T.run_name({"run_name": "mine"}) == "mine"
    monkeypatch.setattr(T, "_hydra_overrides", lambda: [])
    assert T.run_name({}) == "default"
    assert T.study_tag({"study": "a", "tags": {"study": "a"}}) == {"study": "a"} and T.study_tag({"tags": {}}) == {}
    with pytest.raises(ValueError, match="tracking.study and tracking.tags.study disagree"):
        T.study_tag({"study": "a", "tags": {"study": "b"}})


def test_default_run_parent_shows_the_feature_errors(monkeypatch, tmp_path):
    """The real segment, serialize and evaluate stages (shrunk; jittered parents for clones): the
    parent row has the fit's IoU and feature errors and the clones' errors, KS and W1."""
    from mlflow.tracking import MlflowClient

    from mbgen import pipeline
    from mbgen.features import FEATURES

    monkeypatch.setitem(pipeline.STAGES, "generate", ("toy_stages:jitter_clones", ("serialize",)))
    cfg = _tracked_cfg(
        tmp_path, "stages=[segment,serialize,generate,evaluate]", "data.count=3", "data.max_points=2000",
        "serializer.m=200", "serializer.n=12", "serializer.init_grid=10", "serializer.ga.population=8",
        "serializer.ga.generations=2", "serializer.gs.steps=5", "serializer.occupancy.enabled=false",
        "serializer.metrics.resolution=16", "serializer.metrics.iou_grid=16", "model.n_control=12",
        "evaluate.resolution=16", "evaluate.directions=16", "evaluate.refine_evals=5", "evaluate.scanlines=64",
        "evaluate.workers=1", "evaluate.plots.formats=[]", "evaluate.baselines.count=8",
    )
    run_pipeline(cfg, tmp_path / "run")
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    (parent,) = [r for r in client.search_runs([client.get_experiment_by_name("mbgen").experiment_id])
                 if "stage" not in r.data.tags]
    m = parent.data.metrics
    assert 0.0 < m["serialize/median_iou"] <= 1.0 and m["serialize/truth_solids"] == 3.0
    for feat in FEATURES:
        assert f"serialize/median_abs_err_{feat}" in m
        for stat in ("mean_err", "std_err", "ks", "w1"):
            assert f"evaluate/{feat}/{stat}" in m
        assert f"evaluate/gaussian/{feat}/mean_err" not in m
    assert m["generate/clones"] == 8.0 and "evaluate/mean_ks" in m
    summary = (tmp_path / "run" / "summary.md").read_text()
    assert f"volume IoU of the avatars against the true solids median {m['serialize/median_iou']:.3f}" in summary
    assert "8 clones kept of 8 drawn" in summary


def test_code_commit_names_the_checkout_mbgen_runs_from():
    """A run's `git_commit` tag is the commit of mbgen's own code, not of the folder it starts in."""
    import mbgen.tracking as T

    here = Path(T.__file__).resolve().parent
    tracked = subprocess.run(["git", "-C", str(here), "ls-files", "--error-unmatch", "tracking.py"], capture_output=True)
    if tracked.returncode != 0:
        pytest.skip("mbgen is not run from a git checkout that tracks it here (an installed wheel)")
    head = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True)
    got = code_commit()
    assert got.split("-")[0] == head.stdout.strip() and got in (head.stdout.strip(), head.stdout.strip() + "-dirty")


def test_a_long_curve_is_logged_thinned_with_its_first_and_last_step():
    # 20,000 training steps x 4 curves cost ~11 s of SQLite inserts; the dashboard gets <= 1,000 points
    from mbgen.tracking import Tracker, curve_points

    assert list(curve_points(5, 10)) == [0, 1, 2, 3, 4] and len(curve_points(20_000, None)) == 20_000
    with pytest.raises(ValueError, match="max_points must be >= 2"):
        curve_points(10, 1)
    for n in (1001, 2500, 20_000):
        idx = curve_points(n, 1000)
        assert len(idx) <= 1000 and idx[0] == 0 and idx[-1] == n - 1 and np.all(np.diff(idx) > 0)

    class Client:
        batches = []

        def log_batch(self, run_id, metrics=()):
            self.batches.append(list(metrics))

    tr = Tracker(Client(), "run", "exp")
    steps = np.arange(2500)
    tr.log_curve("train/loss", steps * 0.5, steps)
    logged = [m for b in Client.batches for m in b]
    assert len(logged) == len(curve_points(2500)) > 500 and logged[0].step == 0 and logged[-1].step == 2499
    assert all(m.value == 0.5 * m.step for m in logged)
