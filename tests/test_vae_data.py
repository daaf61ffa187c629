import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbgen.metaball import PRINCIPAL_FLIPS, AvatarSet, field
from mbgen.vae import data as D


def _toy(seed=0, N=6, n=8):
    rng = np.random.default_rng(seed)
    k = rng.uniform(0.05, 0.3, (N, n))
    c = rng.normal(0, 0.4, (N, n, 3))
    return AvatarSet(k=k, centers=c)


def test_rotations_are_proper_and_uniformish():
    R = np.asarray(D.random_rotations(jax.random.key(0), 2000))
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)
    # uniform on SO(3): E[R] = 0
    assert np.abs(R.mean(axis=0)).max() < 0.06


def test_rotation_leaves_solid_unchanged():
    av = _toy()
    desc = D.as_descriptors(av)
    aug = D.augment_rotations(desc, jax.random.key(1), 3)
    assert aug.shape == (4 * len(av), av.n, 4)
    np.testing.assert_array_equal(aug[: len(av)], desc)
    pts = np.random.default_rng(2).normal(0, 0.6, (len(av), 200, 3)).astype(np.float32)
    f0 = np.asarray(field(desc[..., 0], desc[..., 1:], pts))
    rot = np.asarray(D.random_rotations(jax.random.key(3), len(av)))
    moved = np.asarray(D.rotate_descriptors(desc, rot))
    pts_rot = np.einsum("aij,amj->ami", rot, pts)
    f1 = np.asarray(field(moved[..., 0], moved[..., 1:], pts_rot))
    np.testing.assert_allclose(f1, f0, rtol=1e-4)
    # the rotated copies change the coordinates (so they are new data), not just the field
    assert np.abs(moved[..., 1:] - desc[..., 1:]).max() > 0.1


def test_stretched_copies_keep_the_weights_and_the_volume_and_move_the_aspects():
    desc = D.orient_descriptors(D.as_descriptors(_toy(N=5)))
    aug = D.augment_stretches(desc, jax.random.key(1), 4, 0.1)
    assert aug.shape == (5 * len(desc), desc.shape[1], 4) and aug.dtype == np.float32
    np.testing.assert_allclose(aug[: len(desc)], desc, rtol=1e-6)
    copies = aug[len(desc):].reshape(4, len(desc), *desc.shape[1:]).astype(np.float64)
    # the weights are the parent's (as a set: the copy is ordered along its own long axis again), so
    # its reach is too; the three spreads multiply to the parent's (volume kept)
    for c in copies:
        np.testing.assert_allclose(np.sort(c[..., 0], axis=1), np.sort(desc[..., 0], axis=1), rtol=1e-6)
    from mbgen.metaball import control_point_spread

    def spreads(d):
        return np.sqrt(np.linalg.eigvalsh(control_point_spread(d[..., 0], d[..., 1:])[1]))

    np.testing.assert_allclose(spreads(copies.reshape(-1, *desc.shape[1:])).prod(axis=1),
                               np.tile(spreads(desc).prod(axis=1), 4), rtol=1e-4)
    # along the parent's principal axes: each copy's spreads are the parent's times that copy's factors
    e = np.asarray(jax.random.normal(jax.random.key(1), (4, len(desc), 1, 3)), dtype=np.float64)
    factors = np.exp(0.1 * (e - e.mean(axis=-1, keepdims=True)))[:, :, 0, :]
    frame = np.sqrt(np.stack([np.diag(c) for c in control_point_spread(desc[..., 0], desc[..., 1:])[1]]))
    for s in range(4):
        np.testing.assert_allclose(np.sort(spreads(copies[s]), axis=1), np.sort(frame * factors[s], axis=1), rtol=1e-4)
    # the aspects move by about sigma sqrt(2) in log (20 draws of 2 aspects: a loose band)
    shift = D.principal_aspects(copies.reshape(-1, *desc.shape[1:])).reshape(4, len(desc), 2) - D.principal_aspects(desc)
    assert 0.05 < shift.std() < 0.3
    # each copy is in its own principal frame, as the originals are
    np.testing.assert_allclose(D.orient_descriptors(copies[0]), copies[0], atol=1e-5)
    # off: the originals alone
    np.testing.assert_allclose(D.augment_stretches(desc, jax.random.key(1), 0, 0.1), desc, rtol=1e-6)
    for copies_, sigma, what in ((-1, 0.1, "stretches"), (2, float("nan"), "stretch"), (2, -0.1, "stretch")):
        with pytest.raises(ValueError, match=f"train.augment.{what} must"):
            D.augment_stretches(desc, jax.random.key(1), copies_, sigma)


def test_shuffle_leaves_solid_unchanged():
    desc = D.as_descriptors(_toy())
    sh = np.asarray(D.shuffle_control_points(jax.random.key(4), jnp.asarray(desc)))
    assert not np.array_equal(sh, desc)
    pts = np.random.default_rng(5).normal(0, 0.6, (len(desc), 300, 3)).astype(np.float32)
    np.testing.assert_allclose(field(sh[..., 0], sh[..., 1:], pts), field(desc[..., 0], desc[..., 1:], pts), rtol=1e-5)
    # a permutation: the same multiset of rows
    np.testing.assert_allclose(np.sort(sh.reshape(len(sh), -1), axis=1), np.sort(desc.reshape(len(desc), -1), axis=1))


@pytest.mark.parametrize("mode", ["channel", "feature"])
def test_standardizer_roundtrip(tmp_path, mode):
    desc = D.as_descriptors(_toy())
    st = D.Standardizer.fit(desc, mode=mode)
    flat = desc.reshape(len(desc), -1)
    z = st.transform(flat)
    if mode == "feature":
        np.testing.assert_allclose(z.mean(axis=0), 0, atol=1e-5)
        np.testing.assert_allclose(z.std(axis=0), 1, atol=1e-4)
    else:
        zz = z.reshape(len(desc), -1, 4)
        np.testing.assert_allclose(zz.mean(axis=(0, 1)), 0, atol=1e-5)
    np.testing.assert_allclose(st.inverse(z), flat, atol=1e-5)
    st2 = D.Standardizer.load(st.save(tmp_path / "s.npz"))
    np.testing.assert_array_equal(st2.mean, st.mean)
    assert st2.mode == mode


def test_sample_batch_shapes_and_standardised():
    desc = D.as_descriptors(_toy())
    st = D.Standardizer.fit(desc)
    b = D.sample_batch(jax.random.key(0), jnp.asarray(desc), 16, shuffle=True, mean=st.mean, std=st.std)
    assert b.shape == (16, desc.shape[1] * 4)
    assert np.all(np.isfinite(np.asarray(b)))


def test_bad_descriptor_sets():
    desc = D.as_descriptors(_toy())
    bad = desc.copy()
    bad[2, 1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        D.as_descriptors(bad, where="x.npz")
    with pytest.raises(ValueError, match="mixed"):
        D.as_descriptors([np.zeros(8), np.zeros(12)])
    with pytest.raises(ValueError, match="at least 2"):
        D.as_descriptors(desc[:1])
    with pytest.raises(ValueError, match="expects n = 40"):
        D.as_descriptors(desc, n_control=40)
    with pytest.raises(ValueError, match="multiple of 4"):
        D.as_descriptors(np.zeros((3, 7)))


def test_size_factoring_keeps_shape_and_fits_the_reach_distribution(tmp_path):
    from mbgen.metaball import reach, scale_avatars

    desc = D.as_descriptors(_toy())
    st = D.Standardizer.fit(desc, size="factored")
    unit, r = st.prepare(desc)
    np.testing.assert_allclose(reach(unit[..., 0]), 1.0, rtol=1e-5)
    np.testing.assert_allclose(r, reach(desc[..., 0]), rtol=1e-6)
    # scaling by the reach gives back the avatar, whose solid is the unit shape scaled by r
    np.testing.assert_allclose(scale_avatars(unit, r), desc, rtol=1e-5, atol=1e-7)
    pts = np.random.default_rng(1).normal(0, 0.3, (len(desc), 200, 3)).astype(np.float32)
    np.testing.assert_allclose(field(unit[..., 0], unit[..., 1:], pts / r[:, None, None]),
                               field(desc[..., 0], desc[..., 1:], pts), rtol=1e-4)
    # the log-normal is fitted to the parents' reaches, and draws follow it
    assert st.log_reach == pytest.approx((np.log(r).mean(), np.log(r).std()))
    draws = np.log(st.sample_reach(jax.random.key(0), 20000))
    assert draws.mean() == pytest.approx(st.log_reach[0], abs=0.01)
    assert draws.std() == pytest.approx(st.log_reach[1], rel=0.03)
    st2 = D.Standardizer.load(st.save(tmp_path / "s.npz"))
    assert (st2.size, st2.log_reach) == (st.size, st.log_reach)
    # a joint standardizer leaves sizes alone, and a file from before factoring loads as joint
    joint = D.Standardizer.fit(desc)
    assert joint.size == "joint" and np.allclose(joint.prepare(desc)[0], desc)
    np.savez(tmp_path / "old.npz", mean=joint.mean, std=joint.std, mode=np.array("channel"))
    assert D.Standardizer.load(tmp_path / "old.npz").size == "joint"
    with pytest.raises(ValueError, match="train.size"):
        D.Standardizer.fit(desc, size="both")


def test_match_slots_undoes_permutations_and_flips_and_keeps_the_solid(tmp_path):
    rng = np.random.default_rng(3)
    base = D.orient_descriptors(D.as_descriptors(_toy(N=2)))[:1]
    copies = []
    for flip in PRINCIPAL_FLIPS:
        perm = rng.permutation(base.shape[1])
        c = base[0][perm].copy()
        c[:, 1:] *= flip
        copies.append(c)
    copies = np.stack(copies)
    matched, template = D.match_slots(copies)
    # every copy lands in the same slots and frame, i.e. all four are the same vector
    for m in matched[1:]:
        np.testing.assert_allclose(m, matched[0], atol=1e-9)
    np.testing.assert_allclose(template, matched[0, :, 1:], atol=1e-9)
    # matching is a proper rotation (det +1) and a permutation: the same weights and the same
    # distances between control points, i.e. the same solid up to a rigid motion
    from scipy.spatial.distance import pdist

    for c, m in zip(copies, matched):
        np.testing.assert_allclose(np.sort(m[:, 0]), np.sort(c[:, 0]))
        np.testing.assert_allclose(np.sort(pdist(m[:, 1:])), np.sort(pdist(c[:, 1:])), atol=1e-9)
    assert all(np.prod(f) == 1 for f in PRINCIPAL_FLIPS)
    # a fitted template is saved with the standardizer and used again for new avatars
    st = D.Standardizer.fit(copies, slots="matched")
    st2 = D.Standardizer.load(st.save(tmp_path / "s.npz"))
    np.testing.assert_array_equal(st2.template, st.template)
    np.testing.assert_allclose(st2.prepare(copies[2:3])[0], st.prepare(copies[:1])[0], atol=1e-9)
    with pytest.raises(ValueError, match="template"):
        D.match_slots(copies, template=np.zeros((3, 3)))


def test_match_slots_with_radius_weight_pairs_blobs_of_equal_size(tmp_path):
    rng = np.random.default_rng(5)
    n = 12
    centres = rng.normal(size=(n, 3)) * np.array([1.0, 0.7, 0.4])
    k = np.linspace(0.01, 0.2, n)
    a = np.concatenate([k[:, None], centres], axis=1)
    # the same positions with the weights dealt out again: a different solid whose blobs sit where a's do
    b = np.concatenate([rng.permutation(k)[:, None], centres], axis=1)
    pair = np.stack([a, b])
    by_position, t3 = D.match_slots(pair)
    assert t3.shape == (n, 3)
    # by position, slot j of b sits on slot j of a, whatever its size
    np.testing.assert_allclose(by_position[1, :, 1:], by_position[0, :, 1:], atol=1e-9)
    assert not np.allclose(by_position[1, :, 0], by_position[0, :, 0])
    # as spheres with a heavy radius weight, each slot holds blobs of one size in both grains
    by_size, t4 = D.match_slots(pair, radius_weight=1e3)
    assert t4.shape == (n, 4)
    np.testing.assert_allclose(by_size[1, :, 0], by_size[0, :, 0])
    np.testing.assert_allclose(t4[:, 3], 1e3 * np.sqrt(by_size[0, :, 0]))
    # the weight travels with the saved standardizer and its template
    st = D.Standardizer.fit(pair, slots="matched", slot_radius=2.0)
    st2 = D.Standardizer.load(st.save(tmp_path / "s.npz"))
    assert st2.slot_radius == 2.0 and st2.template.shape == (n, 4)
    np.testing.assert_allclose(st2.prepare(pair)[0], st.prepare(pair)[0])
    with pytest.raises(ValueError, match="radius_weight"):
        D.match_slots(pair, template=t3, radius_weight=1.0)
    with pytest.raises(ValueError, match="radius_weight"):
        D.match_slots(pair, radius_weight=-1.0)


def test_principal_aspects_are_invariant_and_match_a_known_spread():
    rng = np.random.default_rng(2)
    n = 200
    # equal weights on points with spreads 2 : 1 : 0.5 along x, y, z
    centres = rng.normal(size=(n, 3))
    centres = (centres - centres.mean(axis=0)) / centres.std(axis=0) * np.array([2.0, 1.0, 0.5])
    desc = np.concatenate([np.full((n, 1), 0.01), centres], axis=1)[None]
    a = D.principal_aspects(desc)
    np.testing.assert_allclose(a, [[np.log(0.5), np.log(0.25)]], atol=0.02)
    # a rotation, a permutation and a size change leave them as they are
    from scipy.spatial.transform import Rotation

    moved = desc[0][rng.permutation(n)].copy()
    moved[:, 1:] = 3.0 * moved[:, 1:] @ Rotation.random(random_state=1).as_matrix().T + 5.0
    moved[:, 0] *= 9.0
    np.testing.assert_allclose(D.principal_aspects(moved[None]), a, atol=1e-9)


def test_standardizer_condition_fits_saves_and_draws(tmp_path):
    desc = D.as_descriptors(_toy(N=40))
    st = D.Standardizer.fit(desc, condition="aspect")
    assert st.condition_dim == 2
    c = st.conditions(desc)
    # the parents' conditions, standardised: mean 0, unit spread per component
    np.testing.assert_allclose(c.mean(axis=0), 0.0, atol=1e-5)
    np.testing.assert_allclose(c.std(axis=0), 1.0, atol=1e-4)
    draws = st.sample_conditions(jax.random.key(0), 20000)
    assert draws.shape == (20000, 2)
    np.testing.assert_allclose(draws.mean(axis=0), 0.0, atol=0.03)
    # the draws keep the parents' correlation between elongation and flatness
    np.testing.assert_allclose(np.corrcoef(draws.T)[0, 1], np.corrcoef(c.T)[0, 1], atol=0.03)
    st2 = D.Standardizer.load(st.save(tmp_path / "s.npz"))
    assert st2.condition == "aspect"
    np.testing.assert_allclose(st2.conditions(desc), c)
    # unconditional: no columns
    none = D.Standardizer.fit(desc)
    assert none.condition_dim == 0 and none.conditions(desc).shape == (40, 0)
    assert none.sample_conditions(jax.random.key(0), 3).shape == (3, 0)
    with pytest.raises(ValueError, match="train.condition"):
        D.Standardizer.fit(desc, condition="sphericity")


def test_aspect_sphericity_condition_reads_the_avatars_sphericity(tmp_path):
    from mbgen.features import sphericities
    from mbgen.vae.settings import TrainConfig

    desc = D.as_descriptors(_toy(N=12))
    c = D.aspects_and_sphericity(desc)
    assert c.shape == (12, 3)
    np.testing.assert_array_equal(c[:, :2], D.principal_aspects(desc))
    # the third column is logit phi of the evaluate stage's mesh, inverted exactly
    np.testing.assert_allclose(1.0 / (1.0 + np.exp(-c[:, 2])), sphericities(desc), rtol=1e-12)
    st = D.Standardizer.fit(desc, condition="aspect_sphericity")
    assert st.condition_dim == 3
    np.testing.assert_allclose(st.conditions(desc).std(axis=0), 1.0, atol=1e-4)
    st2 = D.Standardizer.load(st.save(tmp_path / "s.npz"))
    assert st2.condition == "aspect_sphericity"
    np.testing.assert_allclose(st2.conditions(desc), st.conditions(desc))
    assert TrainConfig(condition="aspect_sphericity").condition == "aspect_sphericity"
    with pytest.raises(ValueError, match="aspect_sphericity"):
        TrainConfig(condition="roundness")


def test_park_inactive_keeps_the_solid_and_moves_only_dead_points(tmp_path):
    desc = D.as_descriptors(_toy(seed=7)).copy()
    desc[0, [1, 4], 0] = 0.0
    desc[0, 4, 1:] = [3.0, -2.0, 1.0]  # far out past the surface
    desc[2, 0, 0] = -0.01  # an anomaly counts as inactive
    parked = D.park_inactive(desc)
    pts = np.random.default_rng(8).normal(0, 0.6, (len(desc), 300, 3)).astype(np.float32)
    np.testing.assert_allclose(field(np.maximum(parked[..., 0], 0), parked[..., 1:], pts),
                               field(np.maximum(desc[..., 0], 0), desc[..., 1:], pts), rtol=1e-5)
    live = desc[..., 0] > 0
    np.testing.assert_array_equal(parked[live], desc[live])
    for i, p in ((0, 1), (0, 4), (2, 0)):
        on = np.flatnonzero(live[i])
        d = np.linalg.norm(desc[i, on, 1:] - desc[i, p, 1:], axis=1)
        np.testing.assert_allclose(parked[i, p, 1:], desc[i, on[d.argmin()], 1:])
    # the option is fitted, applied by prepare, saved and read back; an older file reads as keep
    st = D.Standardizer.fit(desc, size="factored", slots="matched", inactive="park")
    x, _ = st.prepare(desc)
    assert np.isclose(np.linalg.norm(x[0, :, 1:][:, None] - x[0, :, 1:][None], axis=-1)
                      + np.eye(desc.shape[1]) * 9, 0).any()  # the parked point sits on an active one
    back = D.Standardizer.load(st.save(tmp_path / "st.npz"))
    assert back.inactive == "park"
    with np.load(tmp_path / "st.npz") as z:
        old = {k: z[k] for k in z.files if k != "inactive"}
    np.savez(tmp_path / "old.npz", **old)
    assert D.Standardizer.load(tmp_path / "old.npz").inactive == "keep"
    with pytest.raises(ValueError, match="train.inactive"):
        D.Standardizer.fit(desc, inactive="drop")
