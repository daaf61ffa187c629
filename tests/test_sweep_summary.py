"""`mbgen -m ...` (toy stages, tests/run_cli.py): the sweep summary of the Hydra callback, the runs'
names and tags, and `mbgen.report --sweep-id` on them."""

import subprocess
import sys
from pathlib import Path

import pandas as pd

RUN_CLI = Path(__file__).with_name("run_cli.py")


def test_sweep_gets_a_summary_named_runs_and_a_report(tmp_path):
    from mlflow.tracking import MlflowClient

    out = subprocess.run(
        [sys.executable, str(RUN_CLI), "-m", "stages=[producer,consumer,jax_devices]", "seed=1,2", "progress=false",
         "tracking.study=toy", "tracking.headline=[consumer/sum,producer/count]"],
        capture_output=True, text=True, cwd=tmp_path, timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    # JAX's INFO line about a missing TPU is not shown; the job still started its backends
    assert "Unable to initialize backend" not in out.stderr
    (sweep,) = (tmp_path / "outputs" / "multirun").iterdir()
    assert (sweep / "0" / "jax_devices" / "devices.txt").exists()
    table = pd.read_csv(sweep / "summary.csv")
    assert list(table["job"]) == [0, 1] and list(table["status"]) == ["finished", "finished"]
    assert list(table["consumer/sum"]) == [6.0, 10.0] and list(table["producer/count"]) == [4.0, 5.0]
    assert table["overrides"][0].split(" ")[1] == "seed=1"
    md = (sweep / "summary.md").read_text()
    assert "| job | overrides | status |" in md and "| 1 | stages=[producer,consumer,jax_devices] seed=2 " in md

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("mbgen").experiment_id])
    parents = {r.info.run_name: r for r in runs if "stage" not in r.data.tags}
    # named from the job's overrides, without those that only say how it ran (progress, tracking.*)
    assert set(parents) == {"stages=[producer,consumer,jax_devices],seed=1", "stages=[producer,consumer,jax_devices],seed=2"}
    for p in parents.values():
        assert p.data.tags["sweep_id"] == sweep.name and p.data.metrics["consumer/sum"] in (6.0, 10.0)
        assert "sweep/summary.md" in {a.path for a in client.list_artifacts(p.info.run_id, "sweep")}
    children = [r for r in runs if r.data.tags.get("stage") == "consumer"]
    assert sorted(c.data.tags["sweep_job"] for c in children) == ["0", "1"]
    assert all(c.data.tags["study"] == "toy" and c.data.tags["sweep_id"] == sweep.name for c in children)

    # the report on the sweep: it finds that the seed varies, and says how to remake the table
    rep = subprocess.run(
        [sys.executable, "-m", "mbgen.report", "--uri", f"sqlite:///{tmp_path / 'mlflow.db'}", "--sweep-id", sweep.name,
         "--metrics", "consumer/sum"],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )
    assert rep.returncode == 0, rep.stderr[-3000:]
    lines = rep.stdout.splitlines()
    assert lines[:4] == ["| seed | consumer/sum |", "|---|---|", "| 1 | 6 |", "| 2 | 10 |"]
    assert f"--sweep-id {sweep.name} --metrics consumer/sum`." in rep.stdout
