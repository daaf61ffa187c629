"""Prior check: known answers on synthetic latents, closed forms, bad input, and the stage."""

from __future__ import annotations

import numpy as np
import pytest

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
