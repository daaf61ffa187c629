"""The train stage's progress bar counts optimiser steps (and a resumed run starts where it stopped)."""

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
