import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import toy_stages

from conftest import compose
from mbgen.config import validate
from mbgen.pipeline import run_pipeline
from mbgen.tracking import StoreError, check_reachable, flatten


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
    assert parent.data.tags["data"] == "default" and "git_commit" in parent.data.tags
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
