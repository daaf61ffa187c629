"""The train stage: its progress bar counts optimiser steps (a resumed run starts where it stopped), and
its model folder is an MLflow artefact."""

from pathlib import Path

import mbgen.progress
from mbgen.vae import train as T
from mbgen.vae.models import VAEConfig

from vae_helpers import toy_avatars


class Bar:
    def __init__(self, iterable, **kw):
        self.kw, self.done, self.closed = kw, kw.get("initial", 0), False

    def update(self, n):
        self.done += n

    def close(self):
        self.closed = True


def test_train_bar_counts_steps(monkeypatch, tmp_path):
    bars = []
    monkeypatch.setattr(mbgen.progress, "progress", lambda it, **kw: bars.append(Bar(it, **kw)) or bars[-1])
    desc = toy_avatars(N=8).vectors().reshape(8, -1, 4)
    vcfg = VAEConfig(n_control=8, encoder=(16,), latent=4, decoder=(16,))
    tcfg = T.TrainConfig(steps=60, batch_size=8, scan_steps=20, checkpoint_every=0)
    T.fit(desc, vcfg, tcfg, checkpoint=tmp_path / "c.npz", stop_at=40, progress_enabled=True)
    T.fit(desc, vcfg, tcfg, checkpoint=tmp_path / "c.npz", progress_enabled=True)
    first, resumed = bars
    assert (first.kw["total"], first.kw["initial"], first.done, first.kw["unit"]) == (40, 0, 40, "step")
    assert (resumed.kw["total"], resumed.kw["initial"], resumed.done) == (60, 40, 60) and resumed.closed


class Recorder:
    def __init__(self):
        self.artifacts, self.metrics = [], {}

    def log_metrics(self, metrics, step=None):
        self.metrics.update(metrics)

    def log_curve(self, key, values, steps):
        pass

    def log_artifact(self, path, subdir=None):
        self.artifacts.append((Path(path), subdir))


def test_train_stage_logs_the_model_folder(tmp_path):
    from mbgen.pipeline import StageContext
    from mbgen.stages.train import run as train_stage

    from vae_helpers import fake_stage, small_cfg

    fake_stage(tmp_path, "serialize", {"avatars.npz": toy_avatars(N=8).save})
    rec = Recorder()
    train_stage(small_cfg("train.steps=20", "train.scan_steps=10", "train.checkpoint_every=0"),
                StageContext(run_dir=tmp_path, stage="train", tracker=rec))
    assert (tmp_path / "train" / "model", "train") in rec.artifacts


def test_a_folder_artefact_keeps_its_name():
    from mbgen.tracking import Tracker

    calls = []

    class Client:
        def log_artifacts(self, run_id, local_dir, artifact_path):
            calls.append((Path(local_dir).name, artifact_path))

    Tracker(Client(), "r", "e").log_artifact(Path(__file__).parent, "train")
    Tracker(Client(), "r", "e").log_artifact(Path(__file__).parent)
    assert calls == [("tests", "train/tests"), ("tests", "tests")]
