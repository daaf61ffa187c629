import numpy as np
import pytest

from mbgen import AvatarSet, Metaball, field


def test_field_matches_formula(rng):
    k = rng.uniform(0.1, 1.0, 5)
    c = rng.normal(size=(5, 3))
    x = rng.normal(size=(7, 3)) * 3
    expect = np.array([sum(k[i] / np.sum((p - c[i]) ** 2) for i in range(5)) for p in x])
    np.testing.assert_allclose(np.asarray(field(k, c, x)), expect, rtol=1e-5)


def test_gradient_matches_finite_differences(rng):
    m = Metaball(k=rng.uniform(0.1, 1.0, 6), centers=rng.normal(size=(6, 3)))
    x = rng.normal(size=(4, 3)) * 2 + 3.0
    g = np.asarray(m.gradient(x), dtype=np.float64)
    h = 1e-3
    fd = np.zeros_like(g)
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd[:, j] = (np.asarray(m.field(x + e), np.float64) - np.asarray(m.field(x - e), np.float64)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=2e-2, atol=1e-5)


def test_batched_field_equals_one_at_a_time(rng):
    k = rng.uniform(0.1, 1.0, (3, 4))
    c = rng.normal(size=(3, 4, 3))
    x = rng.normal(size=(3, 10, 3))
    batched = np.asarray(field(k, c, x))
    single = np.stack([np.asarray(field(k[b], c[b], x[b])) for b in range(3)])
    np.testing.assert_allclose(batched, single, rtol=1e-6)


@pytest.mark.parametrize("k", [1.0, 4.0, 2.5e-9])
def test_one_point_metaball_is_sphere(k):
    r = np.sqrt(k)
    m = Metaball(k=np.array([k]), centers=np.array([[0.3 * r, -r, 2 * r]]))
    mesh = m.mesh()
    assert mesh.is_watertight
    assert abs(mesh.volume / (4 / 3 * np.pi * r**3) - 1) < 0.01
    assert abs(mesh.area / (4 * np.pi * r**2) - 1) < 0.01
    np.testing.assert_allclose(mesh.vertices.mean(axis=0), m.centers[0], atol=0.01 * r)


def test_contains_agrees_with_mesh(rng):
    m = Metaball(k=np.array([1.0, 0.8, 0.5]), centers=np.array([[0, 0, 0], [1.2, 0, 0], [0, 1.0, 0.4]]))
    mesh = m.mesh(resolution=64)
    pts = rng.uniform(-2, 3, size=(3000, 3))
    inside_field = m.contains(pts)
    inside_mesh = mesh.contains(pts)
    # only points within a grid cell of the surface may disagree
    assert np.mean(inside_field == inside_mesh) > 0.995
    assert inside_field.sum() > 100


def test_empty_metaball_refuses_to_mesh():
    with pytest.raises(ValueError, match="empty"):
        Metaball(k=np.zeros(3), centers=np.zeros((3, 3))).mesh()


def test_too_coarse_resolution():
    with pytest.raises(ValueError, match="too coarse"):
        Metaball(k=np.ones(1), centers=np.zeros((1, 3))).mesh(resolution=3)


def test_vector_round_trip(rng):
    m = Metaball(k=rng.uniform(size=40), centers=rng.normal(size=(40, 3)))
    v = m.to_vector()
    assert v.shape == (160,)
    back = Metaball.from_vector(v)
    np.testing.assert_array_equal(back.k, m.k)
    np.testing.assert_array_equal(back.centers, m.centers)


def _avatar_set(rng, N=4, n=5):
    return AvatarSet(
        k=rng.uniform(0.1, 1, (N, n)),
        centers=rng.normal(size=(N, n, 3)),
        names=[f"g{i}" for i in range(N)],
        translation=rng.normal(size=(N, 3)),
        scale=rng.uniform(1, 2, N),
        units="um",
        source="test",
        metrics={"iou": rng.uniform(size=N)},
        meta={"seed": 3},
    )


def test_avatar_file_round_trips_bit_for_bit(tmp_path, rng):
    a = _avatar_set(rng)
    path = a.save(tmp_path / "a.npz")
    b = AvatarSet.load(path)
    for name in ("k", "centers", "translation", "scale"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()
        assert getattr(a, name).dtype == getattr(b, name).dtype
    assert b.names == a.names and b.units == "um" and b.source == "test" and b.meta == {"seed": 3}
    assert b.metrics["iou"].tobytes() == a.metrics["iou"].tobytes()
    # no temporary files are left behind
    assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]


def test_scan_frame_undoes_centring(rng):
    a = _avatar_set(rng)
    m = a.in_scan_frame(1)
    p = rng.normal(size=(5, 3))
    s, t = a.scale[1], a.translation[1]
    np.testing.assert_allclose(np.asarray(m.field(p * s + t)), np.asarray(a[1].field(p)), rtol=1e-4)


def test_human_readable_files(tmp_path, rng):
    a = _avatar_set(rng, N=2, n=3)
    files = a.write_text(tmp_path)
    assert len(files) == 4
    rows = (tmp_path / "g0.csv").read_text().splitlines()
    assert rows[0] == "k,x,y,z" and len(rows) == 4
    assert float(rows[1].split(",")[0]) == a.k[0, 0]


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.__setitem__("k", np.where(np.arange(5) == 2, np.nan, d["k"])), "NaN"),
        (lambda d: d.__setitem__("k", -d["k"]), "negative k"),
        (lambda d: d.__setitem__("centers", d["centers"][:, :, :2]), "centers must have shape"),
    ],
)
def test_bad_avatar_files_are_refused(tmp_path, rng, change, message):
    a = _avatar_set(rng)
    good = a.save(tmp_path / "good.npz")
    with np.load(good) as z:
        d = {k: z[k] for k in z.files}
    change(d)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **d)
    with pytest.raises(ValueError, match=message) as info:
        AvatarSet.load(bad)
    assert str(bad) in str(info.value)


def test_truncated_avatar_file(tmp_path, rng):
    good = _avatar_set(rng).save(tmp_path / "good.npz")
    bad = tmp_path / "cut.npz"
    bad.write_bytes(good.read_bytes()[:200])
    with pytest.raises(ValueError, match="cut.npz"):
        AvatarSet.load(bad)


def test_missing_avatar_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        AvatarSet.load(tmp_path / "nope.npz")


def test_sorted_by_weight_keeps_the_solids(rng):
    a = _avatar_set(rng)
    c = a.sorted_by_weight()
    assert np.all(np.diff(c.k, axis=1) <= 0)
    p = rng.normal(size=(4, 20, 3))
    np.testing.assert_allclose(np.asarray(field(c.k, c.centers, p)), np.asarray(field(a.k, a.centers, p)), rtol=1e-5)
    assert c.names == a.names and c.metrics["iou"] is a.metrics["iou"]


def test_from_descriptors_splits_k_and_centres(rng):
    d = rng.uniform(0.1, 1.0, (3, 5, 4))
    a = AvatarSet.from_descriptors(d, names=["a", "b", "c"], units="mm")
    np.testing.assert_array_equal(a.k, d[..., 0])
    np.testing.assert_array_equal(a.centers, d[..., 1:])
    assert a.names == ["a", "b", "c"] and a.units == "mm"
    with pytest.raises(ValueError, match=r"\(N, n, 4\)"):
        AvatarSet.from_descriptors(d[..., :3])


def test_take_keeps_every_per_avatar_field(rng):
    a = _avatar_set(rng)
    t = a.take(np.array([False, True, False, True]))
    assert t.names == [a.names[1], a.names[3]] and t.units == a.units and t.source == a.source
    for name in ("k", "centers", "translation", "scale"):
        np.testing.assert_array_equal(getattr(t, name), getattr(a, name)[[1, 3]])
    np.testing.assert_array_equal(t.metrics["iou"], a.metrics["iou"][[1, 3]])
    assert a.take([2]).names == [a.names[2]]
    with pytest.raises(ValueError, match="mask of shape"):
        a.take(np.ones(3, bool))


def test_control_point_spread_and_principal_frame_closed_form():
    from mbgen.metaball import centers_in_principal_frame, control_point_spread

    # two equal spheres at (2 ± 1, 5, 0) along x, one switched off far away (weighs nothing)
    k = np.array([[0.5, 0.5, 0.0]])
    c = np.array([[[1.0, 5.0, 0.0], [3.0, 5.0, 0.0], [40.0, 0.0, 0.0]]])
    d, cov = control_point_spread(k, c)
    np.testing.assert_allclose(d[0, :2], [[-1, 0, 0], [1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(cov[0], np.diag([1.0, 0.0, 0.0]), atol=1e-12)
    # rotated onto the principal axes: the pair lies along the first axis
    y = centers_in_principal_frame(k, c @ np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1.0]]))
    np.testing.assert_allclose(np.abs(y[0, :2]), [[1, 0, 0], [1, 0, 0]], atol=1e-12)
