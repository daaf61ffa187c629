"""Prior check: known answers on synthetic latents, closed forms, bad input, and the stage."""

from __future__ import annotations

import numpy as np
import pytest

from mbgen.pipeline import write_manifest
from mbgen.prior import chance_threshold, check_prior, gaussian_kl, moment_estimate

N, D = 290, 16
FAST = dict(chains=2, warmup=200, samples=200, seed=3)


def _latents(loc, std, *, sigma_range=(0.2, 0.5), seed=0):
    """Encoder outputs whose aggregate posterior is exactly N(loc, std²): σ_i given, μ_i ~ N(loc, √(std² − σ_i²))."""
    rng = np.random.default_rng(seed)
    sigma = rng.uniform(*sigma_range, size=(N, D))
    mu = rng.normal(loc, np.sqrt(std**2 - sigma**2))
    return mu, sigma


@pytest.fixture(scope="module")
def standard():
    mu, sigma = _latents(0.0, 1.0)
    return mu, sigma, check_prior(mu, sigma, **FAST)


def test_standard_normal_latents_pass(standard):
    mu, sigma, r = standard
    assert r.verdict == "pass"
    assert not any(r.flags.values()), r.flags
    assert r.counts["active_units"] == D
    # the posterior centres on the closed-form moments, which are ≈ (0, 1) here
    m_loc, m_scale = moment_estimate(mu, sigma)
    np.testing.assert_allclose(r.table["loc_mean"], m_loc, atol=0.02)
    np.testing.assert_allclose(r.table["scale_mean"], m_scale, atol=0.02)
    # interval width for loc ≈ 2·1.96/√N
    width = (r.table["loc_hi"] - r.table["loc_lo"]).to_numpy()
    np.testing.assert_allclose(width, 2 * 1.96 / np.sqrt(N), rtol=0.25)
    assert r.counts["rhat_max"] < 1.05 and r.counts["ess_min"] > 100
    assert r.table["kl_agg"].max() < 0.05


def test_shifted_wide_latents_flagged_on_location_and_scale():
    mu, sigma = _latents(0.5, 2.0)  # N(0.5, 4): variance 4, std 2
    r = check_prior(mu, sigma, **FAST)
    assert r.flags["location_mismatch"] and r.flags["scale_mismatch"]
    assert not r.flags["collapse"]
    assert r.counts["loc_outside"] == D and r.counts["scale_outside"] == D
    np.testing.assert_allclose(r.table["scale_mean"], 2.0, atol=0.3)
    # KL(N(0.5, 2²) ‖ N(0, 1)) = ½ (4 + 0.25 − 1 − ln 4)
    np.testing.assert_allclose(r.table["kl_agg"].mean(), 0.5 * (4.25 - 1 - np.log(4)), rtol=0.15)
    assert r.verdict == "location mismatch, scale mismatch"


def test_collapsed_encoder_flagged():
    rng = np.random.default_rng(1)
    mu = rng.normal(0.0, 0.02, size=(N, D))
    sigma = rng.uniform(0.97, 1.0, size=(N, D))
    r = check_prior(mu, sigma, **FAST)
    assert r.flags["collapse"]
    assert r.counts["active_units"] == 0
    assert r.table["kl_grain"].max() < 0.01
    # the aggregate itself is ≈ N(0, 1): collapse is the only thing wrong
    assert not r.flags["location_mismatch"] and not r.flags["scale_mismatch"]
    assert r.verdict == "collapse"


def test_marginal_likelihood_sees_collapse_as_zero_spread():
    rng = np.random.default_rng(1)
    mu = rng.normal(0.0, 0.02, size=(N, D))
    sigma = rng.uniform(0.97, 1.0, size=(N, D))
    r = check_prior(mu, sigma, likelihood="marginal", **FAST)
    assert r.flags["scale_mismatch"] and r.flags["collapse"]
    assert r.table["scale_hi"].max() < 0.5


def test_closed_forms():
    assert gaussian_kl(0.0, 1.0) == pytest.approx(0.0)
    assert gaussian_kl(1.0, 1.0) == pytest.approx(0.5)
    mu = np.array([[0.0], [2.0]])
    sigma = np.array([[1.0], [1.0]])
    loc, scale = moment_estimate(mu, sigma)
    assert loc[0] == pytest.approx(1.0) and scale[0] == pytest.approx(np.sqrt(2.0))
    # binomial(128, 0.05) 99 % quantile, scipy-independent check: P(X > 13) < 0.01 <= P(X > 12)
    from math import comb

    tail = lambda k: sum(comb(128, j) * 0.05**j * 0.95 ** (128 - j) for j in range(k + 1, 129))
    t = chance_threshold(128, 0.95, 0.01)
    assert tail(t) <= 0.01 < tail(t - 1)


@pytest.mark.parametrize(
    "mu, sigma, match",
    [
        (np.zeros((1, 4)), np.ones((1, 4)), "N >= 2"),
        (np.zeros((5, 4)), np.ones((5, 3)), "must match"),
        (np.full((5, 4), np.nan), np.ones((5, 4)), "non-finite"),
        (np.zeros((5, 4)), np.zeros((5, 4)), "> 0"),
    ],
)
def test_bad_input(mu, sigma, match):
    with pytest.raises(ValueError, match=match):
        check_prior(mu, sigma, **FAST)


def test_too_few_draws_rejected():
    with pytest.raises(ValueError, match="samples >= 4"):
        check_prior(np.zeros((5, 2)), np.ones((5, 2)), chains=2, warmup=0, samples=2)


# ----------------------------------------------------------------------------------------------
# posterior predictive and the stage (the VAE is faked behind encode_parents / load_decoder)
# ----------------------------------------------------------------------------------------------
def _radius(z):
    return 1.0 + 0.3 * np.tanh(z[:, 0])


def _sphere_decoder(z):
    """One-control-point metaballs: k = r² gives a sphere of radius r(z)."""
    z = np.asarray(z)
    v = np.zeros((len(z), 4))
    v[:, 0] = _radius(z) ** 2
    return v


def test_posterior_predictive_sphere_volumes():
    from mbgen.prior import clone_features, posterior_predictive

    samples = {"loc": np.full((2, 5, 3), 0.5), "scale": np.full((2, 5, 3), 2.0)}
    out = posterior_predictive(_sphere_decoder, samples, clones=6, rng=0)
    assert out["z_prior"].shape == (6, 3) and out["aggregate"].shape == (6, 4)
    # with loc = 0.5, scale = 2 fixed the aggregate latents are 0.5 + 2 ε
    again = posterior_predictive(_sphere_decoder, samples, clones=6, rng=0)
    np.testing.assert_array_equal(out["z_aggregate"], again["z_aggregate"])
    feats, rejected = clone_features(out["aggregate"], resolution=32)
    assert rejected == 0 and len(feats) == 6
    r = _radius(out["z_aggregate"])
    np.testing.assert_allclose(feats["V"], 4 / 3 * np.pi * r**3, rtol=0.03)
    if "A" in feats:
        np.testing.assert_allclose(feats["A"], 4 * np.pi * r**2, rtol=0.03)


def test_clone_features_counts_empty_avatars():
    from mbgen.prior import clone_features

    v = np.zeros((2, 4))
    v[0, 0] = 1.0  # unit sphere; v[1] has k = 0: no solid
    feats, rejected = clone_features(v, resolution=24)
    assert rejected == 1 and len(feats) == 1


def _cfg(overrides):
    from mbgen.config import compose

    return compose(overrides)


def test_stage_writes_verdict_table_and_plots(tmp_path, monkeypatch):
    import pandas as pd

    import mbgen.stages.prior_check as prior_stage
    from mbgen.metaball import AvatarSet
    from mbgen.pipeline import load_manifest, run_stage, write_summary

    # a mismatched latent space, so the flags must reach the metrics (the pass case is covered above)
    loc, std, verdict = 0.5, 2.0, "location mismatch, scale mismatch"
    grains, dims = 200, 6
    rng = np.random.default_rng(5)
    (tmp_path / "serialize").mkdir()
    (tmp_path / "train" / "model").mkdir(parents=True)
    (tmp_path / "train" / "model" / "config.json").write_text("{}")  # the decoder and encoder are faked below
    AvatarSet(k=rng.uniform(0.5, 1.5, (grains, 1)), centers=np.zeros((grains, 1, 3))).save(
        tmp_path / "serialize" / "avatars.npz")
    for stage in ("serialize", "train"):
        write_manifest(tmp_path, stage)
    seen = {}

    def fake_encode(model_dir, x):
        seen["dir"], seen["shape"] = model_dir, x.shape
        sigma = rng.uniform(0.2, 0.5, (len(x), dims))
        return rng.normal(loc, np.sqrt(std**2 - sigma**2)), sigma

    monkeypatch.setattr(prior_stage, "encode_parents", fake_encode)
    monkeypatch.setattr(prior_stage, "load_decoder", lambda model_dir: _sphere_decoder)
    cfg = _cfg(["prior_check.chains=2", "prior_check.warmup=150", "prior_check.samples=150",
                "prior_check.ppc.clones=8", "prior_check.ppc.resolution=24", "progress=false"])
    metrics = run_stage(cfg, tmp_path, "prior_check")

    assert seen["dir"] == tmp_path / "train" / "model" and seen["shape"] == (grains, 4)
    out = tmp_path / "prior_check"
    table = pd.read_csv(out / "summary.csv")
    assert len(table) == dims and {"loc_lo", "scale_hi", "kl_agg", "kl_grain", "active", "loc_rhat"} <= set(table)
    text = (out / "verdict.md").read_text()
    assert f"**Verdict: {verdict}**" in text and "Posterior predictive" in text
    assert metrics["location_mismatch"] == 1.0 and metrics["scale_mismatch"] == 1.0 and metrics["collapse"] == 0.0
    assert metrics["active_units"] == dims
    ppc = pd.read_csv(out / "ppc.csv")
    assert "V" in set(ppc["feature"]) and ppc["ks"].between(0, 1).all()
    for png in ("intervals.png", "kl.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    assert "verdict.md" in load_manifest(tmp_path, "prior_check")["files"]
    assert f"**Verdict: {verdict}**" in write_summary(tmp_path, {"prior_check": metrics}).read_text()


def test_stage_needs_finished_train(tmp_path):
    from mbgen.pipeline import run_stage

    cfg = _cfg(["progress=false"])
    with pytest.raises(FileNotFoundError, match="has not finished"):
        run_stage(cfg, tmp_path, "prior_check")
    assert not (tmp_path / "prior_check" / "verdict.md").exists()


def test_encode_and_decode_through_a_saved_vae(tmp_path):
    """The two functions that know the VAE's API, against a real (untrained) saved model."""
    train = pytest.importorskip("mbgen.vae.train", reason="mbgen.vae is not on this branch yet")
    pytest.importorskip("mbgen.generate", reason="mbgen.generate is not on this branch yet")
    from flax import nnx

    from mbgen.prior import encode_parents, load_decoder
    from mbgen.vae.data import Standardizer
    from mbgen.vae.models import VAE, VAEConfig

    rng = np.random.default_rng(0)
    desc = rng.normal(0.0, 1.0, (12, 3, 4))
    vcfg = VAEConfig(n_control=3, encoder=(16,), latent=5, decoder=(16,))
    vae = VAE(vcfg, rngs=nnx.Rngs(0))
    standardizer = Standardizer.fit(desc)
    train.save_model(tmp_path / "model", vae, standardizer, {})
    mu, sigma = encode_parents(tmp_path / "model", desc.reshape(12, -1))
    ref_mu, ref_logvar = train.encode(vae, standardizer, desc)
    np.testing.assert_allclose(mu, ref_mu, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sigma, np.exp(0.5 * ref_logvar), rtol=1e-5)
    out = load_decoder(tmp_path / "model")(mu)
    assert out.shape == (12, 12) and (out[:, 0::4] >= 0).all()
    with pytest.raises(ValueError, match="finite"):
        encode_parents(tmp_path / "model", np.full((2, 12), np.nan))


@pytest.mark.slow
def test_stage_on_a_trained_vae(tmp_path):
    """serialize (toy avatars) -> the real train stage -> prior_check; the two active-unit counts agree."""
    pytest.importorskip("mbgen.vae.train", reason="mbgen.vae is not on this branch yet")
    pytest.importorskip("mbgen.generate", reason="mbgen.generate is not on this branch yet")

    from mbgen.metaball import AvatarSet
    from mbgen.pipeline import run_stage

    rng = np.random.default_rng(0)
    N, n = 120, 8
    base = rng.normal(0, 1, (n, 3))
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    size = rng.uniform(0.5, 1.5, (N, 1, 1))
    centers = base[None] * rng.uniform(0.3, 1.0, (N, 1, 3)) * size * 0.5
    (tmp_path / "serialize").mkdir()
    AvatarSet(k=np.broadcast_to(0.12 * size[..., 0] ** 2, (N, n)).copy(), centers=centers).save(
        tmp_path / "serialize" / "avatars.npz")
    write_manifest(tmp_path, "serialize")
    cfg = _cfg(["model.n_control=8", "model.encoder=[64,32]", "model.latent=8", "model.decoder=[32,64]",
                "train.steps=600", "train.batch_size=32", "train.learning_rate=1e-3", "train.annealer.steps=200",
                "train.augment.rotations=1", "prior_check.chains=2", "prior_check.warmup=200",
                "prior_check.samples=200", "prior_check.ppc.clones=8", "prior_check.ppc.resolution=24",
                "progress=false"])
    trained = run_stage(cfg, tmp_path, "train")
    checked = run_stage(cfg, tmp_path, "prior_check")
    assert checked["active_units"] == trained["active_units"]
    text = (tmp_path / "prior_check" / "verdict.md").read_text()
    assert ("collapse: **yes**" in text) == bool(checked["collapse"])
    assert ("location mismatch: **yes**" in text) == bool(checked["location_mismatch"])


def test_unmeasurable_clone_counts_as_rejected(monkeypatch):
    """A decoded clone whose mesh the features refuse (e.g. not watertight) is rejected, not fatal."""
    import mbgen.features
    from mbgen.prior import clone_features

    calls = []

    def picky(mesh, **kw):
        calls.append(1)
        if len(calls) == 1:
            raise ValueError("mesh: mesh is not closed (8 boundary edges)")
        return {"V": float(mesh.volume), "A": float(mesh.area)}

    monkeypatch.setattr(mbgen.features, "shape_features", picky)
    v = np.array([[1.0, 0, 0, 0], [2.0, 0, 0, 0]])
    feats, rejected = clone_features(v, resolution=24, progress=False)
    assert rejected == 1 and len(feats) == 1


def test_predictive_table_has_units(tmp_path):
    import json

    import pandas as pd

    from mbgen.prior import PriorCheck, decoded_units, verdict_markdown

    counts = dict(dims=4, grains=10, rhat_max=1.0, ess_min=400, active_units=4, loc_outside=0, scale_outside=0,
                  outside_allowed_by_chance=1, kl_agg_total=0.1, kl_grain_total=2.0)
    flags = dict(collapse=False, location_mismatch=False, scale_mismatch=False, not_converged=False)
    ppc = pd.DataFrame([dict(feature="V", prior_mean=2.0, aggregate_mean=2.1, rel_mean_diff=-0.05, ks=0.1),
                        dict(feature="phi", prior_mean=0.9, aggregate_mean=0.9, rel_mean_diff=0.0, ks=0.05)])
    for size, units, want in (("joint", "mm", "| V | mm³ |"), ("factored", "mm", "| V | reach³ |")):
        (tmp_path / "config.json").write_text(json.dumps({"units": units, "train": {"size": size}}))
        unit = decoded_units(tmp_path)
        text = verdict_markdown(PriorCheck(None, flags, counts, {}, 0.0), interval_mass=0.95, active_threshold=0.01,
                                chains=1, samples=10, ppc=ppc, units=unit)
        assert "| feature | unit | prior mean |" in text and want in text and "| phi | – |" in text
        assert ("units of the grain's reach" in text) == (size == "factored")
    with pytest.raises(ValueError, match="config.json: cannot read"):
        decoded_units(tmp_path / "nowhere")
