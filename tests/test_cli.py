"""The `mbgen` command end to end (subprocesses on the toy stages of toy_stages.py) and its run folders."""

import signal
import subprocess
import sys
import time
from pathlib import Path

from mbgen import cli, pipeline

RUN_CLI = Path(__file__).with_name("run_cli.py")


def _mbgen(cwd, *args, timeout=300):
    return subprocess.run([sys.executable, str(RUN_CLI), *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def test_runs_started_together_get_their_own_folders(tmp_path, monkeypatch):
    # the same second and, at first, the same random suffix: the exclusive mkdir still tells them apart
    suffixes = iter(["aaaaaa", "aaaaaa", "bbbbbb"])
    monkeypatch.setattr(cli.time, "strftime", lambda fmt: "2026-01-01_00-00-00")
    monkeypatch.setattr(cli.secrets, "token_hex", lambda n: next(suffixes))
    a, b = cli.new_folder(tmp_path / "runs"), cli.new_folder(tmp_path / "runs")
    assert a != b and a.is_dir() and b.is_dir() and b.name == "2026-01-01_00-00-00-bbbbbb"


def test_run_folder_overrides(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (new,) = cli.run_folder_overrides(["seed=1"])
    assert new.startswith("hydra.run.dir=outputs/runs/") and Path(new.split("=", 1)[1]).is_dir()
    assert cli.run_folder_overrides(["seed=1"]) != [new]
    assert cli.run_folder_overrides(["run_dir=R"]) == ["hydra.run.dir=R"]
    (tmp_path / "R" / ".hydra").mkdir(parents=True)
    run_dir, subdir = cli.run_folder_overrides(["run_dir=R"])
    assert run_dir == "hydra.run.dir=R" and subdir.startswith("hydra.output_subdir=.hydra/")
    (sweep,) = cli.run_folder_overrides(["-m", "seed=1,2"])
    assert sweep.startswith("hydra.sweep.dir=outputs/multirun/")
    assert cli.run_folder_overrides(["hydra.run.dir=x"]) == [] and cli.run_folder_overrides(["--help"]) == []


def test_help_shows_usage_stages_and_groups(tmp_path):
    out = _mbgen(tmp_path, "--help")
    assert out.returncode == 0, out.stderr[-2000:]
    text = out.stdout
    assert "Usage:" in text and "powered by Hydra" not in text and len(text.splitlines()) < 80
    for stage in pipeline.STAGES:
        assert f"\n  {stage} " in text
    assert "data: cobble_20" in text and "on_stale" in text and "Examples:" in text
    assert not (tmp_path / "outputs").exists()


def test_run_dir_keeps_its_record_and_user_errors_are_one_line(tmp_path):
    run = tmp_path / "R"
    out = _mbgen(tmp_path, "stages=[producer]", f"run_dir={run}", "tracking.enabled=false")
    assert out.returncode == 0, out.stderr[-3000:]
    assert (run / ".hydra" / "config.yaml").exists() and "stage producer" in (run / "cli.log").read_text()
    assert not (tmp_path / "outputs").exists()
    assert "# mbgen run summary" in out.stdout
    # consumer is missing: one line naming it and the command, exit 2, the first run's record kept
    out = _mbgen(tmp_path, "stages=[reporter]", f"run_dir={run}", "tracking.enabled=false")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    (line,) = [x for x in out.stderr.splitlines() if "ERROR" in x]
    assert f"{run / 'consumer'}: stage 'consumer' has not finished" in line
    assert f"mbgen stages=[consumer,reporter] run_dir={run}" in line
    assert (run / ".hydra" / "config.yaml").exists() and len(list((run / ".hydra").glob("*/config.yaml"))) == 1
    out = _mbgen(tmp_path, "-v", "stages=[reporter]", f"run_dir={run}", "tracking.enabled=false")
    assert out.returncode != 0 and "Traceback" in out.stderr and "NotFinished" in out.stderr


def _start_until_sleeping(tmp_path, *args):
    """`mbgen ARGS` (toy stages) in the background, returned once its sleeper stage has started."""
    proc = subprocess.Popen([sys.executable, str(RUN_CLI), *args], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    for _ in range(600):
        if list(tmp_path.glob("outputs/runs/*/sleeper/started")) or proc.poll() is not None:
            break
        time.sleep(0.5)
    assert proc.poll() is None, proc.stderr.read()[-3000:]
    return proc


def test_sigterm_marks_the_runs_killed(tmp_path):
    from mlflow.tracking import MlflowClient

    proc = _start_until_sleeping(tmp_path, "stages=[producer,sleeper]", "progress=false")
    try:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err[-3000:]
    assert "Traceback" not in err and "interrupted; rerun the same command with run_dir=" in err.splitlines()[-1]
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("mbgen").experiment_id])
    status = {r.data.tags.get("stage", "parent"): r.info.status for r in runs}
    assert status == {"parent": "KILLED", "producer": "FINISHED", "sleeper": "KILLED"}


def test_ctrl_c_is_one_line(tmp_path):
    proc = _start_until_sleeping(tmp_path, "stages=[sleeper]", "tracking.enabled=false", "progress=false")
    try:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "Traceback" not in err, err[-3000:]
    assert "interrupted; rerun the same command with run_dir=" in err.splitlines()[-1]


def test_bad_config_stops_before_anything_runs(tmp_path):
    run = tmp_path / "R"
    assert _mbgen(tmp_path, "stages=[producer]", f"run_dir={run}", "tracking.enabled=false").returncode == 0
    for bad, key in (("train.steps=-1", "train.steps"), ("train.steps=abc", "train.steps"), ("+trian.steps=10", "trian"),
                     ("no_such_key=1", "no_such_key")):
        out = _mbgen(tmp_path, "stages=[producer]", f"run_dir={run}", "tracking.enabled=false", bad)
        assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr[-3000:]
        (line,) = out.stderr.strip().splitlines()
        assert key in line
        # the finished stage is untouched, and no run folder was made for the failed call
        assert pipeline.stage_done(run, "producer")
        assert not (tmp_path / "outputs").exists() and not list((run / ".hydra").glob("*/"))
