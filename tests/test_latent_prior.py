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
