"""Distribution comparison, novelty and baselines on samples with known answers."""

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from mbgen import AvatarSet
from mbgen.compare import (
    compare_populations,
    comparison_markdown,
    descriptor_distances,
    gaussian_baseline,
    jitter_baseline,
    nearest_descriptors,
    novelty,
)
from mbgen.features import FEATURES


def table(rng, n, shift=0.0):
    base = {"A": 10.0, "V": 4.0, "CSF": 0.7, "Dn": 2.0, "Ds": 2.2, "Dns": 0.9, "phi": 0.9, "C": 0.95}
    return pd.DataFrame({k: v + 0.1 * v * rng.standard_normal(n) + shift for k, v in base.items()})


def avatars(rng, count, n=6, name="p"):
    c = rng.normal(size=(count, n, 3)) * 0.4
    k = rng.uniform(0.02, 0.08, (count, n))
    return AvatarSet(k=k, centers=c, names=[f"{name}{i}" for i in range(count)])


def test_identical_samples_have_zero_errors():
    p = table(np.random.default_rng(0), 200)
    t = compare_populations(p, p.copy())
    assert list(t.index) == list(FEATURES)
    for stat in ("mean_err", "std_err", "ks", "w1"):
        assert np.allclose(t[stat], 0.0, atol=1e-12), stat


def test_shifted_sample_reports_the_shift():
    p = table(np.random.default_rng(1), 300)
    delta = 0.05
    t = compare_populations(p, p + delta)
    np.testing.assert_allclose(t["mean_err"], delta / p.mean().abs(), rtol=1e-9)
    np.testing.assert_allclose(t["std_err"], 0.0, atol=1e-12)
    # W1 between a sample and its translate is exactly the translation
    np.testing.assert_allclose(t["w1"], delta / p.std(ddof=1), rtol=1e-9)
    far = compare_populations(p, p + 100.0)
    np.testing.assert_allclose(far["ks"], 1.0)


def test_scaled_sample_reports_the_std_error():
    p = table(np.random.default_rng(2), 100)
    g = p.mean() + 1.5 * (p - p.mean())
    t = compare_populations(p, g)
    np.testing.assert_allclose(t["std_err"], 0.5, rtol=1e-9)
    np.testing.assert_allclose(t["mean_err"], 0.0, atol=1e-12)


def test_comparison_needs_data():
    p = table(np.random.default_rng(3), 10)
    with pytest.raises(ValueError, match="generated: feature 'A' has 1"):
        compare_populations(p, p.iloc[:1])
    with pytest.raises(ValueError, match="no column"):
        compare_populations(p, p.drop(columns="phi"))


def test_descriptor_distance_ignores_order_and_rotation():
    rng = np.random.default_rng(4)
    a = avatars(rng, 3)
    perm = rng.permutation(a.n)
    rot = Rotation.random(random_state=5).as_matrix()
    b = AvatarSet(k=a.k[:, perm], centers=a.centers[:, perm] @ rot.T)
    d = descriptor_distances(b, a)
    assert np.allclose(np.diag(d), 0.0, atol=1e-6)  # |p|²+|q|²-2p·q rounding
    assert np.all(d[~np.eye(3, dtype=bool)] > 0.05)
    # without the canonical frame a rotation is a different shape, a permutation is not
    raw = descriptor_distances(b, a, canonical=False)
    assert np.all(np.diag(raw) > 0.05)
    assert descriptor_distances(AvatarSet(k=a.k[:, perm], centers=a.centers[:, perm]), a, canonical=False)[0, 0] < 1e-6


def test_nearest_descriptors_matches_all_pairs():
    rng = np.random.default_rng(9)
    a, b = avatars(rng, 15), avatars(rng, 25)
    d = descriptor_distances(a, b)
    j, dist = nearest_descriptors(a, b, refine=2)
    np.testing.assert_array_equal(j, d.argmin(axis=1))
    np.testing.assert_array_equal(dist, d.min(axis=1))
    self_d = descriptor_distances(b, b, exclude_self=True)
    j, dist = nearest_descriptors(b, b, exclude_self=True)
    assert np.all(j != np.arange(len(b)))
    np.testing.assert_allclose(dist, self_d.min(axis=1), rtol=1e-12)


def test_ranking_error_stays_under_the_bound_the_refinement_skips_by():
    """_chamfer_fast is within _RANK_ERROR (R_a + R_b) of the exact distance (the derivation's
    7.7e-4 included), near pairs and self pairs (where the square root amplifies most) included."""
    from mbgen import compare as C

    rng = np.random.default_rng(12)
    a = avatars(rng, 40, n=10)
    b = AvatarSet(k=np.concatenate([a.k[:10], avatars(rng, 10, n=10).k]),
                  centers=np.concatenate([a.centers[:10] + 1e-4, avatars(rng, 10, n=10).centers]))
    pa, ma, wa = C._padded(a, True)
    pb, mb, wb = C._padded(b, True)
    flips = C.PRINCIPAL_FLIPS
    var = np.concatenate([pa[:, None, :, :3] * flips[None, :, None, :],
                          np.broadcast_to(pa[:, None, :, 3:], (len(pa), len(flips), pa.shape[1], 1))], axis=-1)
    pb32 = pb.astype(np.float32)
    approx = C._chamfer_fast(var.astype(np.float32), wa.astype(np.float32), pb32, np.sum(pb32 * pb32, -1),
                             wb.astype(np.float32))
    exact = descriptor_distances(a, b)
    ra = np.linalg.norm(pa, axis=-1).max(axis=1, where=ma, initial=0.0)
    rb = np.linalg.norm(pb, axis=-1).max(axis=1, where=mb, initial=0.0)
    assert np.all(np.abs(approx - exact) <= 7.7e-4 * (ra[:, None] + rb[None])) and 7.7e-4 < C._RANK_ERROR


def test_nearest_descriptors_with_inactive_points_and_small_chunks():
    # rows ranked and refined many at a time: switched-off points (k = 0) of either side and column chunks
    # smaller than b change nothing against the all-pairs distances
    rng = np.random.default_rng(11)
    a, b = avatars(rng, 30), avatars(rng, 20)
    ka, kb = np.array(a.k), np.array(b.k)
    ka[::3, :3] = 0.0
    kb[::4, -2:] = 0.0
    a, b = AvatarSet(k=ka, centers=a.centers), AvatarSet(k=kb, centers=b.centers)
    d = descriptor_distances(a, b)
    j, dist = nearest_descriptors(a, b, chunk=7)
    np.testing.assert_array_equal(j, d.argmin(axis=1))
    # the refinement stacks rows of as many active points (here 3 and 6) and gives the bits the
    # one-row Chamfer distance of descriptor_distances gives
    np.testing.assert_array_equal(dist, d.min(axis=1))


def test_novelty_flags_copies_and_passes_new_draws():
    rng = np.random.default_rng(6)
    parents = avatars(rng, 40)
    pf = table(rng, 40)
    copies = AvatarSet(k=parents.k[:, ::-1], centers=parents.centers[:, ::-1], names=[f"c{i}" for i in range(40)])
    s, per = novelty(pf, pf.copy(), parents, copies)
    assert s["copying"] == 1.0 and s["descriptor_copy_rate"] == 1.0 and s["descriptor_nn_ratio"] < 1e-6
    assert list(per["nearest_parent"]) == parents.names and per["copy"].all()
    new = avatars(rng, 40, name="n")
    s, per = novelty(pf, table(rng, 40), parents, new)
    assert s["copying"] == 0.0 and s["descriptor_copy_rate"] == 0.0
    assert 0.6 < s["descriptor_nn_ratio"] < 1.6 and 0.6 < s["feature_nn_ratio"] < 1.6
    # parents with a little jitter match the distributions well but are near-copies
    near = jitter_baseline(parents, 40, 0, jitter=0.03)
    s, _ = novelty(pf, table(rng, 40), parents, near)
    assert s["copying"] == 1.0 and s["descriptor_nn_ratio"] < 0.5
    # parents redrawn at other sizes are new by physical descriptors but copies of their shapes
    f = np.exp(rng.normal(0, 0.5, 40))
    resized = AvatarSet(k=parents.k * f[:, None] ** 2, centers=parents.centers * f[:, None, None], names=[f"r{i}" for i in range(40)])
    s, per = novelty(pf, pf.copy(), parents, resized)
    assert s["shape_copy_rate"] == 1.0 and s["shape_nn_ratio"] < 1e-6 and s["copying"] == 1.0
    assert s["descriptor_copy_rate"] < 1.0 and per["copy"].all()
    s, _ = novelty(pf, table(rng, 40), parents, new)
    assert s["shape_copy_rate"] == 0.0 and 0.6 < s["shape_nn_ratio"] < 1.6


def test_baselines_are_seeded_and_valid():
    rng = np.random.default_rng(7)
    parents = avatars(rng, 30)
    g1 = gaussian_baseline(parents, 50, 1)
    g2 = gaussian_baseline(parents, 50, 1)
    assert np.array_equal(g1.k, g2.k) and len(g1) == 50 and g1.n == parents.n
    assert np.all(g1.k >= 0) and np.all(g1.k.max(axis=1) > 0)
    # the PCA model keeps the parents' descriptor mean and covariance (within sampling error)
    big = gaussian_baseline(parents, 20000, 2, variance=1.0)
    np.testing.assert_allclose(big.centers.mean(axis=0), parents.centers.mean(axis=0), atol=0.02)
    j = jitter_baseline(parents, 50, 3, jitter=0.0)
    assert all(any(np.allclose(j.centers[i], p) for p in parents.centers) for i in range(len(j)))
    with pytest.raises(ValueError, match="jitter must be"):
        jitter_baseline(parents, 5, 0, jitter=-1.0)


def test_markdown_table_has_every_generator():
    rng = np.random.default_rng(8)
    p = table(rng, 50)
    tables = {"clones": compare_populations(p, table(rng, 60)), "gaussian": compare_populations(p, table(rng, 60, 0.1))}
    md = comparison_markdown(tables, {"clones": {"copying": 0.0}, "gaussian": {"copying": 1.0}}, units="mm")
    assert "| V (mm³) |" in md and "gaussian mean err %" in md and "**yes**" in md
    assert md.count("\n|") >= len(FEATURES) + 4


def test_baselines_pass_the_clones_validity_check_and_deliver_the_count():
    """With generation's check, a baseline keeps only single solids and draws until it has `count` of them."""
    from mbgen.generate import check_solids

    rng = np.random.default_rng(9)
    # single solids: blobs on a shell; some Gaussian draws of them fall apart into pieces
    c = rng.normal(size=(20, 6, 3))
    c *= rng.uniform(0.2, 0.45, (20, 6, 1)) / np.linalg.norm(c, axis=-1, keepdims=True)
    parents = AvatarSet(k=rng.uniform(0.02, 0.06, (20, 6)), centers=c, names=[f"p{i}" for i in range(20)])
    check = dict(resolution=16, coarse=12, fine=24, max_pieces=1)
    raw = gaussian_baseline(parents, 40, 4)
    assert not check_solids(raw.vectors().reshape(40, -1, 4), **check)[0].all()
    g = gaussian_baseline(parents, 40, 4, validate=check)
    assert len(g) == 40 and check_solids(g.vectors().reshape(40, -1, 4), **check)[0].all()
    assert g.meta["drawn"] > 40 and g.meta["accepted"] >= 40
    assert g.meta["acceptance_rate"] == g.meta["accepted"] / g.meta["drawn"] < 1
    j = jitter_baseline(parents, 30, 5, jitter=0.05, validate=check)
    assert len(j) == 30 and check_solids(j.vectors().reshape(30, -1, 4), **check)[0].all()
    with pytest.raises(ValueError, match=r"gaussian baseline: 40 valid draws asked.*acceptance rate.*cap of 40 draws"):
        gaussian_baseline(parents, 40, 4, validate=check, max_draws=40)
