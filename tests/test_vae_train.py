
import jax
import jax.numpy as jnp
import numpy as np

from mbgen.vae.data import orient_descriptors
import pytest

from mbgen.pipeline import StageContext
from mbgen.stages.train import run as train_stage
from mbgen.vae import train as T
from mbgen.vae.models import VAEConfig

from vae_helpers import fake_stage, small_cfg, toy_avatars

SMALL_V = VAEConfig(n_control=8, encoder=(64, 32), latent=8, decoder=(32, 64))


def test_beta_schedules():
    lin = T.AnnealerConfig(steps=100)
    np.testing.assert_allclose(T.beta_schedule(np.array([0, 25, 50, 100, 500]), lin), [0, 0.25, 0.5, 1, 1])
    cyc = T.AnnealerConfig(steps=100, schedule="cyclical", cycles=2, ratio=0.5)
    # cycle length 50, ramp over its first 25 steps, then 1; after 100 steps 1 for good
    np.testing.assert_allclose(T.beta_schedule(np.array([0, 10, 25, 40, 50, 60, 99, 100, 300]), cyc),
                               [0, 0.4, 1, 1, 0, 0.4, 1, 1, 1], atol=1e-6)
    off = T.AnnealerConfig(enabled=False)
    np.testing.assert_allclose(T.beta_schedule(np.array([0, 7]), off), [1, 1])
    with pytest.raises(ValueError, match="schedule"):
        T.AnnealerConfig(schedule="cosine")
    with pytest.raises(ValueError, match="train.slot_radius"):
        T.TrainConfig(slot_radius=-1.0)
    with pytest.raises(ValueError, match="train.condition_noise"):
        T.TrainConfig(condition_noise=-0.1)


def test_vae_loss_closed_form():
    x = jnp.ones((2, 4))
    mu, logvar = jnp.zeros((2, 3)), jnp.zeros((2, 3))
    loss, recon, kl = T.vae_loss(x, x, mu, logvar, 1.0)
    assert float(loss) == 0 and float(kl) == 0
    # x̂ off by 2 in one of d = 4 entries: (1/d) Σ = 1; μ = 1 in one dim, σ = e in another
    x_hat = x.at[:, 0].add(2.0)
    mu = mu.at[:, 0].set(1.0)
    logvar = logvar.at[:, 1].set(2.0)
    loss, recon, kl = T.vae_loss(x, x_hat, mu, logvar, 0.5)
    expect_kl = 0.5 * (1.0 + (np.exp(2.0) - 2.0 - 1.0))
    np.testing.assert_allclose([recon, kl, loss], [1.0, expect_kl, 1.0 + 0.5 * expect_kl], rtol=1e-6)


def _tcfg(**kw):
    """The paper's training (TrainConfig.paper), shrunk; rotations/shuffle set train.augment."""
    augment = T.AugmentConfig(rotations=kw.pop("rotations", 1), shuffle=kw.pop("shuffle", True))
    base = dict(steps=600, batch_size=32, learning_rate=1e-3, scan_steps=100, checkpoint_every=200,
                annealer=T.AnnealerConfig(steps=200), augment=augment)
    base.update(kw)
    return T.TrainConfig.paper(**base)


def test_toy_vae_beats_mean_predictor_and_keeps_kl():
    av = toy_avatars()
    desc = av.vectors().reshape(len(av), -1, 4)
    tcfg = _tcfg(steps=1500, scan_steps=250, checkpoint_every=0, rotations=0, shuffle=False, standardize="feature", recon_weight=1000.0,
                 annealer=T.AnnealerConfig(steps=500))
    trainer, state, hist = T.fit(desc, SMALL_V, tcfg)
    assert hist["step"].tolist() == list(range(1500))
    model = trainer.model(state)
    mu, _ = T.encode(model, trainer.standardizer, desc)
    x_hat = T.decode(model, trainer.standardizer, mu)
    # the model works on oriented descriptors (principal frame, slots along the long axis)
    x = orient_descriptors(desc).reshape(len(desc), -1)
    mse_model = np.mean((x_hat.reshape(len(x), -1) - x) ** 2)
    mse_mean = np.mean((x - x.mean(axis=0)) ** 2)
    assert mse_model < 0.95 * mse_mean
    # not collapsed: the KL term stays away from 0 and some latent units carry information
    assert hist["kl"][-100:].mean() > 0.01
    assert T.active_units(mu) >= 1
    assert hist["beta"][-1] == 1.0


def test_encoding_each_training_row_once_gives_the_same_step():
    """Fewer parents than a batch, no shuffling: the trainer encodes the 10 rows once and gathers.
    One step from the same state, batch and ε must equal encoding all 32 batch rows (to round-off)."""
    av = toy_avatars(N=10)
    desc = av.vectors().reshape(len(av), -1, 4)
    tcfg = _tcfg(rotations=0, shuffle=False, standardize="feature")
    once = T.build_trainer(desc, SMALL_V, tcfg)
    every = T.build_trainer(desc, SMALL_V, tcfg, encode_once=False)
    assert once.encode_rows is not None and every.encode_rows is None
    (x, c, rows), key = once.batch_and_key(jnp.asarray(5))
    assert len(np.unique(np.asarray(rows))) < len(rows)  # the batch repeats parents
    params = once.init_state().params
    (loss_a, _), grads_a = once.loss_and_grads(params, (x, c, rows), key, 0.5)
    (loss_b, _), grads_b = every.loss_and_grads(params, (x, c, rows), key, 0.5)
    np.testing.assert_allclose(float(loss_a), float(loss_b), rtol=1e-6)
    for a, b in zip(jax.tree_util.tree_leaves(grads_a), jax.tree_util.tree_leaves(grads_b)):
        scale = float(np.abs(np.asarray(b)).max())
        assert scale > 0
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-5 * scale)
    # shuffled slots make every drawn row new: nothing to share
    assert T.build_trainer(desc, SMALL_V, _tcfg(rotations=0, shuffle=True)).encode_rows is None


def test_stretched_copies_join_the_training_set_and_off_leaves_it_as_it_was(tmp_path):
    desc = toy_avatars(N=6).vectors().reshape(6, -1, 4)
    plain = T.build_trainer(desc, SMALL_V, _tcfg(rotations=0, shuffle=False))
    # off (the default), whatever augment.stretch says: the same training set, so the same checkpoint
    off = T.build_trainer(desc, SMALL_V, _tcfg(rotations=0, shuffle=False, augment=T.AugmentConfig(stretch=0.3)))
    assert off.data_hash == plain.data_hash and off.data.shape == plain.data.shape == (6, *plain.data.shape[1:])
    on = T.build_trainer(desc, SMALL_V, _tcfg(rotations=0, shuffle=False, augment=T.AugmentConfig(stretches=2)))
    assert on.data.shape[0] == 3 * 6 and on.data_hash != plain.data_hash
    # an aspect-conditioned trainer reads the stretched rows with their own aspects, not their parents'
    cond = np.asarray(T.build_trainer(desc, SMALL_V, _tcfg(rotations=0, shuffle=False, condition="aspect",
                                                           augment=T.AugmentConfig(stretches=2))).cond)
    assert cond.shape == (18, 2) and not np.allclose(cond[6:12], cond[:6])
    # a checkpoint resumes under another augment.stretch while stretches is 0, and not under stretches=2
    ckpt = tmp_path / "ck.npz"
    T.fit(desc, SMALL_V, _tcfg(rotations=0, shuffle=False, steps=200), checkpoint=ckpt, stop_at=100)
    T.fit(desc, SMALL_V, _tcfg(rotations=0, shuffle=False, steps=200, augment=T.AugmentConfig(stretch=0.3)),
          checkpoint=ckpt, stop_at=100)
    # the refusal says that stretched copies, which a small set trains with, are part of the training set
    with pytest.raises(ValueError, match="different training set.*stretched copies are part of the training set: "
                                         "2 of each grain here, 0 in the checkpoint.*small_set.stretches"):
        T.fit(desc, SMALL_V, _tcfg(rotations=0, shuffle=False, steps=200, augment=T.AugmentConfig(stretches=2)),
              checkpoint=ckpt, stop_at=100)


def test_resume_gives_the_same_result(tmp_path):
    desc = toy_avatars(N=12).vectors().reshape(12, -1, 4)
    tcfg = _tcfg()
    _, full, h_full = T.fit(desc, SMALL_V, tcfg, checkpoint=tmp_path / "a.npz")
    _, part, _ = T.fit(desc, SMALL_V, tcfg, checkpoint=tmp_path / "b.npz", stop_at=400)
    assert int(part.step) == 400
    trainer, resumed, h_res = T.fit(desc, SMALL_V, tcfg, checkpoint=tmp_path / "b.npz")
    assert int(resumed.step) == 600
    for a, b in zip(jax.tree_util.tree_leaves(full.params), jax.tree_util.tree_leaves(resumed.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    for key in ("step", "recon", "kl", "beta"):
        np.testing.assert_allclose(h_full[key], h_res[key], rtol=1e-6)
    # a checkpoint written for another model size is refused with a clear message
    other = VAEConfig(n_control=8, encoder=(48, 32), latent=8, decoder=(32, 48))
    with pytest.raises(ValueError, match="model"):
        T.fit(desc, other, tcfg, checkpoint=tmp_path / "b.npz")
    with pytest.raises(ValueError, match="different training set") as refused:
        T.fit(desc[::-1].copy(), SMALL_V, tcfg, checkpoint=tmp_path / "b.npz")
    assert "stretched" not in str(refused.value)  # neither side has stretched copies: other avatars
    with pytest.raises(ValueError, match="different settings"):
        T.fit(desc, SMALL_V, _tcfg(learning_rate=3e-4), checkpoint=tmp_path / "b.npz")
    # a checkpoint that predates a key inside a block (novelty_stop.prior, d6096c6) resumes: it
    # was trained with that key's default
    from mbgen.io.files import read_npz, write_npz
    arrays, header = read_npz(tmp_path / "b.npz", T.CHECKPOINT_FORMAT, T.FORMAT_VERSION, "VAE")
    del header["train"]["novelty_stop"]["prior"]
    write_npz(tmp_path / "old.npz", arrays, header)
    T.load_checkpoint(tmp_path / "old.npz", trainer)
    # novelty_stop off: its draw (generate's, through the YAML) does not change the training
    off = T.NoveltyStopConfig(prior_scale=3.0)
    T.fit(desc, SMALL_V, _tcfg(novelty_stop=off), checkpoint=tmp_path / "b.npz")
    with pytest.raises(ValueError, match="different settings"):
        T.fit(desc, SMALL_V, _tcfg(novelty_stop=T.NoveltyStopConfig(enabled=True)), checkpoint=tmp_path / "b.npz")
    # fewer steps than the checkpoint holds: refused, not the longer-trained model handed back
    with pytest.raises(ValueError, match=r"checkpoint at step 600 > train.steps=400; delete"):
        T.fit(desc, SMALL_V, _tcfg(steps=400), checkpoint=tmp_path / "b.npz")


def test_bad_training_sets():
    desc = toy_avatars(N=4).vectors().reshape(4, -1, 4)
    with pytest.raises(ValueError, match="at least 2"):
        T.fit(desc[:1], SMALL_V, _tcfg())
    with pytest.raises(ValueError, match="expects n = 8"):
        T.fit(desc[:, :6], SMALL_V, _tcfg())
    bad = desc.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        T.fit(bad, SMALL_V, _tcfg())


def test_train_stage_writes_a_self_sufficient_model(tmp_path):
    cfg = small_cfg("train.steps=300")
    av = toy_avatars(N=10)
    fake_stage(tmp_path, "serialize", {"avatars.npz": av.save})
    ctx = StageContext(run_dir=tmp_path, stage="train")
    metrics = train_stage(cfg, ctx)
    assert metrics["steps"] == 300 and np.isfinite(metrics["recon"])
    out = tmp_path / "train"
    assert (out / "training.png").stat().st_size > 1000
    lines = (out / "history.csv").read_text().splitlines()
    assert lines[0] == "step,loss,recon,kl,beta" and len(lines) == 301
    model, st, config = T.load_model(out / "model", expect=cfg.model)
    assert config["parents"] == 10 and config["units"] == "mm"
    # the saved model alone reproduces the parents' latents
    mu, _ = T.encode(model, st, av.vectors().reshape(10, -1, 4))
    with np.load(out / "model" / "latents.npz") as z:
        np.testing.assert_allclose(mu, z["mu"], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="sizes"):
        T.load_model(out / "model", expect=VAEConfig(n_control=8, encoder=(64,), latent=8, decoder=(64,)))


@pytest.mark.parametrize("settings", ["default", "paper"])
def test_vae_benchmark_trains_what_it_names(settings):
    """The speed benchmark times the shipped training (or the paper's) at the paper's sizes."""
    from mbgen.bench import bench_vae

    out = bench_vae(settings=settings, n_parents=4, chunk=2, plain_steps=2, repeat=1, clones=8)
    if settings == "default":  # conf/train/default.yaml: unit reach, matched slots, aspect-conditioned
        assert (out["size"], out["slots"], out["condition_dim"], out["rotations"]) == ("factored", "matched", 2, 0)
    else:  # TrainConfig.paper()
        assert (out["size"], out["slots"], out["condition_dim"], out["rotations"], out["shuffle"]) == ("joint", "sorted", 0, 9, 1)
    keys = ["nnx_jit_ms_per_step", "plain_step_ms_per_step", "scan_ms_per_step", "decode_1000_s"]
    # 4 parents < batch 64: the default (unshuffled) trainer encodes them once, timed beside every-row
    assert out["encode_once"] == int(settings == "default")
    for key in keys + (["scan_every_row_ms_per_step"] if out["encode_once"] else []):
        assert np.isfinite(out[key]) and out[key] > 0, key
    with pytest.raises(ValueError, match="settings"):
        bench_vae(settings="fast")


def test_novelty_stop_keeps_the_last_novel_model(tmp_path, monkeypatch):
    """train.novelty_stop: stops at the first check over max_copy_rate, keeps the last check's state
    under it, and a resume of the stopped run trains no further."""
    desc = toy_avatars(N=6).vectors().reshape(6, -1, 4)
    ns = T.NoveltyStopConfig(enabled=True, every=200, draws=16, max_copy_rate=0.1)
    tcfg = _tcfg(novelty_stop=ns)
    # the check itself: a fraction of the draws, on a real (barely trained) model
    trainer, state, _ = T.fit(desc, SMALL_V, _tcfg(steps=100))
    rate = T.NoveltyCheck(trainer, desc, ns)(state)
    assert 0.0 <= rate <= 1.0
    # it draws as generate does (train.novelty_stop.prior etc. take generate's): around the
    # posteriors of the model being checked
    import mbgen.generate as G
    seen = {}
    real = G.draw_clone_inputs
    monkeypatch.setattr(G, "draw_clone_inputs", lambda *a, **kw: seen.update(kw) or real(*a, **kw))
    T.NoveltyCheck(trainer, desc, ns)(state)
    assert (seen["prior"], seen["prior_scale"], seen["factors"]) == ("aggregate", 2.0, "smoothed")
    np.testing.assert_allclose(seen["mu"], T.encode(trainer.model(state), trainer.standardizer, desc)[0], atol=1e-6)
    # scripted rates: checks at 200 and 400 pass, 600 fails, so the model of step 400 is kept
    rates = iter([0.0, 0.05, 0.5])
    monkeypatch.setattr(T.NoveltyCheck, "__call__", lambda self, s: next(rates))
    _, stopped, hist = T.fit(desc, SMALL_V, _tcfg(steps=1000, novelty_stop=ns), checkpoint=tmp_path / "c.npz")
    assert int(stopped.step) == 400 and int(hist["novelty_stopped"][0]) == 400
    np.testing.assert_allclose(hist["novelty_step"], [200, 400, 600])
    np.testing.assert_allclose(hist["novelty_copy_rate"], [0.0, 0.05, 0.5])
    _, plain, _ = T.fit(desc, SMALL_V, _tcfg(steps=1000), stop_at=400)
    for a, b in zip(jax.tree_util.tree_leaves(plain.params), jax.tree_util.tree_leaves(stopped.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    # resumed: the stopped run is finished (no check is called again: the script is spent)
    _, again, _ = T.fit(desc, SMALL_V, _tcfg(steps=1000, novelty_stop=ns), checkpoint=tmp_path / "c.npz")
    assert int(again.step) == 400
    with pytest.raises(ValueError, match="train.novelty_stop.max_copy_rate"):
        T.NoveltyStopConfig(max_copy_rate=1.5)
    # its draw is checked as generate's is, naming train.novelty_stop
    with pytest.raises(ValueError, match="train.novelty_stop.factors 'smoothed' needs train.novelty_stop.prior=aggregate"):
        T.NoveltyStopConfig(enabled=True, prior="standard", factors="smoothed")
    with pytest.raises(ValueError, match="train.novelty_stop.prior_scale must be > 0"):
        T.NoveltyStopConfig(enabled=True, prior_scale=0.0)


def test_train_stage_records_the_novelty_checks(tmp_path):
    cfg = small_cfg("train.steps=300", "train.novelty_stop.enabled=true", "train.novelty_stop.every=100",
                    "train.novelty_stop.draws=16", "train.novelty_stop.max_copy_rate=1.0")
    fake_stage(tmp_path, "serialize", {"avatars.npz": toy_avatars(N=10).save})
    metrics = train_stage(cfg, StageContext(run_dir=tmp_path, stage="train"))
    assert metrics["steps"] == 300 and 0 <= metrics["novelty_copy_rate"] <= 1
    config = T.load_model(tmp_path / "train" / "model")[2]
    assert sorted(config["novelty_checks"]) == ["100", "200", "300"] and config["novelty_stopped"] is None
    # the checks drew with the parents' sizes and aspects as the stage saved them beside their latents
    desc = toy_avatars(N=10).vectors().reshape(10, -1, 4)
    check = T.NoveltyCheck(T.build_trainer(desc, cfg.model, cfg.train), desc, cfg.train.novelty_stop)
    with np.load(tmp_path / "train" / "model" / "latents.npz") as z:
        assert check.cond.shape[1] == 2  # the default model is aspect-conditioned and size-factored
        np.testing.assert_allclose(check.log_reach, np.log(z["reach"]), rtol=1e-6)
        np.testing.assert_allclose(check.cond, z["cond"], rtol=1e-6)
