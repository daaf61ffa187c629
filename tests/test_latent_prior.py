"""The priors generation draws z from, on a mixture with a known answer."""

import jax
import numpy as np
import pytest

from mbgen.generate import sample_latents
from mbgen.latent_prior import sample_prior


def test_aggregate_prior_reproduces_a_known_two_dimensional_mixture():
    mu = np.array([[-3.0, 0.0], [3.0, 1.0]])
    sd = np.array([[0.5, 0.5], [1.0, 0.2]])
    z = sample_prior(jax.random.key(0), 40_000, 2, kind="aggregate", mu=mu, logvar=2 * np.log(sd))
    left = z[:, 0] < 0  # the components are 6 standard deviations apart: the sign tells them apart
    assert left.mean() == pytest.approx(0.5, abs=0.01)
    for part, m, s in ((z[left], mu[0], sd[0]), (z[~left], mu[1], sd[1])):
        np.testing.assert_allclose(part.mean(axis=0), m, atol=0.03)
        np.testing.assert_allclose(part.std(axis=0), s, rtol=0.03)
    # the width factor scales each component's spread and leaves its centre: by the law of total
    # variance Var z = mean_i (s σ_i)² + Var_i μ_i
    wide = sample_prior(jax.random.key(1), 40_000, 2, kind="aggregate", mu=mu, logvar=2 * np.log(sd), scale=2.0)
    np.testing.assert_allclose(wide.var(axis=0), (4 * sd**2).mean(axis=0) + mu.var(axis=0), rtol=0.03)


def test_standard_prior_is_the_paper_draw_and_bad_choices_fail():
    key = jax.random.key(3)
    np.testing.assert_array_equal(sample_prior(key, 5, 4), sample_latents(key, 5, 4))
    with pytest.raises(ValueError, match="generate.prior: 'vamp' is not one of"):
        sample_prior(key, 5, 4, kind="vamp")
    with pytest.raises(ValueError, match="needs the parents"):
        sample_prior(key, 5, 4, kind="aggregate")
    with pytest.raises(ValueError, match=r"must both be \(N >= 1, 4\)"):
        sample_prior(key, 5, 4, kind="aggregate", mu=np.zeros((3, 2)), logvar=np.zeros((3, 2)))


def _joint_normal(n, rho, seed=0):
    """n draws of a 2-D normal (z, f), unit variances, correlation rho."""
    rng = np.random.default_rng(seed)
    z = rng.standard_normal(n)
    f = rho * z + np.sqrt(1 - rho**2) * rng.standard_normal(n)
    return z[:, None], f[:, None]


def test_conditional_factors_reproduce_a_known_joint_normals_correlation():
    from mbgen.latent_prior import draw_factors, fit_conditional

    mu, f = _joint_normal(20_000, 0.7)
    # noiseless encoder (σ → 0): f | z has slope 0.7 and variance 1 − 0.49
    zm, fm, coef, resid = fit_conditional(mu, None, f)
    assert coef[0, 0] == pytest.approx(0.7, abs=0.02) and resid[0, 0] == pytest.approx(0.51, abs=0.02)
    z = np.asarray(jax.random.normal(jax.random.key(0), (20_000, 1)))
    got = draw_factors(jax.random.key(1), z, kind="conditional", mu=mu, logvar=None, factors=f)
    assert np.corrcoef(z[:, 0], got[:, 0])[0, 1] == pytest.approx(0.7, abs=0.02)
    assert got.std() == pytest.approx(1.0, abs=0.02) and got.mean() == pytest.approx(0.0, abs=0.03)
    # an encoder posterior of variance 0.75 around means of variance 0.25: the aggregate z has
    # variance 1 and covariance 0.5 x 0.7 with f, so the drawn correlation is 0.35, not 0.7
    # (the posterior noise attenuates the slope; an inactive unit, σ = 1, would get none)
    logvar = np.full_like(mu, np.log(0.75))
    got = draw_factors(jax.random.key(1), z, kind="conditional", mu=0.5 * mu, logvar=logvar, factors=f)
    assert np.corrcoef(z[:, 0], got[:, 0])[0, 1] == pytest.approx(0.35, abs=0.02)
    assert got.std() == pytest.approx(1.0, abs=0.02)
    # parents spread twice as wide as the prior (sd 2): a z from N(0, I) is read through the copula,
    # so the drawn f keeps its unit variance and its correlation 0.7 with z; read as an aggregate
    # draw it would lose variance (slope 0.35 on unit z: var 0.51 + 0.1225)
    wide = dict(mu=2 * mu, logvar=None, factors=f)
    got = draw_factors(jax.random.key(1), z, kind="conditional", prior="standard", **wide)
    assert got.std() == pytest.approx(1.0, abs=0.02)
    assert np.corrcoef(z[:, 0], got[:, 0])[0, 1] == pytest.approx(0.7, abs=0.02)
    got = draw_factors(jax.random.key(1), z, kind="conditional", prior="aggregate", **wide)
    assert got.var() == pytest.approx(0.51 + 0.35**2, abs=0.03)
    # the ridge shrinks towards independent factors of the parents' spread
    *_, coef, resid = fit_conditional(mu, None, f, ridge=1e6)
    assert abs(coef[0, 0]) < 1e-4 and resid[0, 0] == pytest.approx(f.var(), rel=1e-3)


def test_conditional_factors_do_not_interpolate_a_dozen_parents_in_many_dimensions():
    """12 parents, 64 latent dims, factors unrelated to z. Regressed on the noiseless means the
    factors are explained exactly (a deterministic, extrapolated f(z)); with the encoder noise of
    the 62 inactive dims in z's covariance only the 2 active units explain any, at about the
    chance level of 2 predictors on 12 points (2 / 11)."""
    from mbgen.latent_prior import fit_conditional

    explained, exact = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        mu = 1e-3 * rng.standard_normal((12, 64))
        mu[:, :2] = rng.standard_normal((12, 2))  # two active units, the rest at the prior
        logvar = np.zeros((12, 64))
        logvar[:, :2] = np.log(0.01)
        f = rng.standard_normal((12, 3))
        *_, resid = fit_conditional(mu, logvar, f)
        explained.append(1 - np.diag(resid) / f.var(axis=0))
        *_, resid = fit_conditional(mu, None, f)
        exact.append(1 - np.diag(resid) / f.var(axis=0))
    assert np.min(exact) > 0.99
    assert 0.05 < np.mean(explained) < 0.3
    with pytest.raises(ValueError, match="factor_ridge"):
        fit_conditional(mu, logvar, f, ridge=-1)


def test_parent_factors_are_the_picked_parents_with_jitter():
    from mbgen.latent_prior import draw_factors

    mu = np.array([[-3.0, 0.0], [3.0, 1.0]])
    f = np.array([[1.0, -1.0], [2.0, 1.0]])
    z, pick = sample_prior(jax.random.key(0), 5000, 2, kind="aggregate", mu=mu, logvar=np.zeros_like(mu), with_pick=True)
    exact = draw_factors(jax.random.key(1), z, kind="parent", mu=mu, logvar=None, factors=f, pick=pick, jitter=0)
    np.testing.assert_array_equal(exact, f[pick])
    got = draw_factors(jax.random.key(1), z, kind="parent", mu=mu, logvar=None, factors=f, pick=pick, jitter=0.5)
    np.testing.assert_allclose((got - f[pick]).std(axis=0), 0.5 * f.std(axis=0), rtol=0.05)
    _, none = sample_prior(jax.random.key(0), 5, 2, with_pick=True)
    with pytest.raises(ValueError, match="needs generate.prior=aggregate"):
        draw_factors(jax.random.key(1), z[:5], kind="parent", mu=mu, logvar=None, factors=f, pick=none)
    with pytest.raises(ValueError, match="generate.factors: 'copula' is not one of"):
        draw_factors(jax.random.key(1), z[:5], kind="copula", mu=mu, logvar=None, factors=f)


def test_smoothed_factors_keep_the_parents_mean_and_variance():
    from mbgen.latent_prior import draw_factors

    rng = np.random.default_rng(3)
    mu = rng.normal(size=(12, 4))
    f = rng.normal([0.5, -1.0], [0.3, 2.0], (12, 2))
    z, pick = sample_prior(jax.random.key(0), 40000, 4, kind="aggregate", mu=mu, logvar=np.zeros_like(mu), with_pick=True)
    kw = dict(mu=mu, logvar=None, factors=f, pick=pick, jitter=0.5)
    smoothed = draw_factors(jax.random.key(1), z, kind="smoothed", **kw)
    parent = draw_factors(jax.random.key(1), z, kind="parent", **kw)
    # the parents' (ML) mean and variance, which the picks alone reproduce up to sampling noise
    np.testing.assert_allclose(smoothed.mean(axis=0), f[pick].mean(axis=0), atol=0.02 * f.std(axis=0).max())
    np.testing.assert_allclose(smoothed.var(axis=0), f[pick].var(axis=0), rtol=0.03)
    # the plain jitter widens each variance by 1 + j^2
    np.testing.assert_allclose(parent.var(axis=0), 1.25 * f[pick].var(axis=0), rtol=0.03)
    # the same draws, shrunk about the parents' mean
    np.testing.assert_allclose(smoothed, f.mean(axis=0) + (parent - f.mean(axis=0)) / np.sqrt(1.25), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="smoothed needs generate.prior=aggregate"):
        draw_factors(jax.random.key(1), z[:5], kind="smoothed", mu=mu, logvar=None, factors=f, pick=-np.ones(5, int))
