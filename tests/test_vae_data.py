import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbgen.metaball import AvatarSet, field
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
