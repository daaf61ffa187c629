"""Shape features against closed forms, invariances, and bad input (SPEC §5)."""

import math
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy import integrate
from scipy.spatial.transform import Rotation
from skimage import draw, measure

from mbgen import AvatarSet, Metaball
from mbgen.features import FEATURES, projected_area, projected_outline, shape_features, shape_features_many, sphericities, mesh_measures

RES = 48  # conf/evaluate/default.yaml resolution


def ramanujan(a, b):
    h = ((a - b) / (a + b)) ** 2
    return math.pi * (a + b) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))


def ellipsoid_area(a, b, c):
    def element(theta, phi):
        st, ct = math.sin(theta), math.cos(theta)
        return st * math.sqrt(
            (b * c * st * math.cos(phi)) ** 2 + (a * c * st * math.sin(phi)) ** 2 + (a * b * ct) ** 2
        )

    return integrate.dblquad(element, 0, 2 * math.pi, 0, math.pi, epsabs=1e-10)[0]


def ellipsoid_mesh(a, b, c, resolution=RES):
    """Marching cubes of the ellipsoid at `resolution` cells along its longest side (as mesh_metaball)."""
    h = 2 * max(a, b, c) / resolution
    axes = [np.arange(-s - 2 * h, s + 2 * h, h) for s in (a, b, c)]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    r = np.sqrt((x / a) ** 2 + (y / b) ** 2 + (z / c) ** 2)  # linear in distance along rays
    v, f, _, _ = measure.marching_cubes(r, level=1.0, spacing=(h, h, h))
    m = trimesh.Trimesh(v + [ax[0] for ax in axes], f)
    if m.volume < 0:
        m.invert()
    return m


def sphere_metaball(radius=1.0):
    return Metaball(k=np.array([radius**2]), centers=np.zeros((1, 3)))


def test_metaball_sphere_is_a_sphere():
    f = shape_features(sphere_metaball(1.5), resolution=RES, details=True)
    for key in ("phi", "C", "CSF", "Dns"):
        assert f[key] == pytest.approx(1.0, rel=0.01), key
    assert f["V"] == pytest.approx(4 / 3 * math.pi * 1.5**3, rel=0.01)
    assert f["A"] == pytest.approx(4 * math.pi * 1.5**2, rel=0.01)
    assert f["Dn"] == pytest.approx(3.0, rel=0.01) and f["Ds"] == pytest.approx(3.0, rel=0.01)
    assert f["A_p"] == pytest.approx(math.pi * 1.5**2, rel=0.01)
    assert f["P_p"] == pytest.approx(2 * math.pi * 1.5, rel=0.01)


@pytest.mark.parametrize("abc", [(3.0, 2.0, 1.0), (2.0, 2.0, 1.0)])
def test_ellipsoid_closed_forms(abc):
    a, b, c = abc
    rot = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix()
    mesh = ellipsoid_mesh(a, b, c)
    mesh.apply_transform(np.block([[rot, np.array([[5.0], [-2.0], [1.0]])], [np.zeros((1, 3)), 1.0]]))
    f = shape_features(mesh, details=True)
    assert f["V"] == pytest.approx(4 / 3 * math.pi * a * b * c, rel=0.01)
    assert f["A"] == pytest.approx(ellipsoid_area(a, b, c), rel=0.01)
    assert f["A_p"] == pytest.approx(math.pi * a * b, rel=0.01)
    assert f["P_p"] == pytest.approx(ramanujan(a, b), rel=0.01)
    assert f["CSF"] == pytest.approx(c / math.sqrt(a * b), rel=0.01)
    assert [f["L_s"], f["L_i"], f["L_l"]] == pytest.approx([2 * c, 2 * b, 2 * a], rel=0.01)
    # the largest shadow is seen along the shortest axis (the rotated z axis)
    assert abs(np.dot([f["u_x"], f["u_y"], f["u_z"]], rot[:, 2])) > 0.999
    assert f["C"] == pytest.approx(math.pi * math.sqrt(4 * a * b) / ramanujan(a, b), rel=0.01)


def test_cube_closed_forms():
    a = 2.0
    f = shape_features(trimesh.creation.box((a, a, a)), details=True)
    assert f["V"] == pytest.approx(a**3, rel=1e-9)
    assert f["A"] == pytest.approx(6 * a**2, rel=1e-9)
    assert f["CSF"] == pytest.approx(1.0, rel=1e-9)
    # seen along a body diagonal the cube's shadow is a regular hexagon of side a·sqrt(2/3)
    assert f["A_p"] == pytest.approx(math.sqrt(3) * a**2, rel=1e-4)
    assert f["P_p"] == pytest.approx(6 * a * math.sqrt(2 / 3), rel=1e-3)
    assert np.abs([f["u_x"], f["u_y"], f["u_z"]]) == pytest.approx(np.full(3, 1 / math.sqrt(3)), abs=1e-2)


def test_shadow_of_non_convex_body_counts_overlap_once():
    # two unit cubes far apart along x, offset by 1/2 in y and z: seen along x their squares
    # overlap in a 1/2 x 1/2 square, which Cauchy's formula and the contour length count twice
    c1 = trimesh.creation.box((1, 1, 1))
    c2 = trimesh.creation.box((1, 1, 1))
    c2.apply_translation([3.0, 0.5, 0.5])
    two = trimesh.util.concatenate([c1, c2])
    area, perimeter = projected_outline(two, [1.0, 0.0, 0.0])
    assert area == pytest.approx(1.75, rel=1e-3)
    assert perimeter == pytest.approx(6.0, rel=1e-9)


def grain():
    """A non-convex three-lobed metaball, fixed."""
    return Metaball(
        k=np.array([0.30, 0.18, 0.12]),
        centers=np.array([[0.0, 0.0, 0.0], [0.75, 0.15, 0.0], [-0.2, 0.65, 0.3]]),
    )


def test_rotation_translation_invariance():
    rng = np.random.default_rng(3)
    mesh = grain().mesh(RES)
    ref = shape_features(mesh)
    for _ in range(3):
        moved = mesh.copy()
        moved.apply_transform(np.block([[Rotation.random(random_state=rng).as_matrix(), rng.normal(size=(3, 1)) * 10], [np.zeros((1, 3)), 1.0]]))
        f = shape_features(moved)
        for key in FEATURES:
            assert f[key] == pytest.approx(ref[key], rel=2e-3), key


def test_scaling():
    s = 2.5
    mesh = grain().mesh(RES)
    ref = shape_features(mesh)
    big = mesh.copy()
    big.apply_scale(s)
    f = shape_features(big)
    power = {"A": 2, "V": 3, "Dn": 1, "Ds": 1}
    for key in FEATURES:
        assert f[key] == pytest.approx(ref[key] * s ** power.get(key, 0), rel=2e-3), key


def test_vertices_faces_input_and_inward_winding():
    box = trimesh.creation.box((1.0, 2.0, 3.0))
    soup_v = box.vertices[box.faces].reshape(-1, 3)  # an STL-like triangle soup
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)[:, ::-1]  # wound inward
    f = shape_features((soup_v, soup_f))
    assert f["V"] == pytest.approx(6.0) and f["A"] == pytest.approx(22.0)


def test_bad_meshes_are_refused():
    tet_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    tet_f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert shape_features((tet_v, tet_f))["V"] == pytest.approx(1 / 6)
    box = trimesh.creation.box()
    with pytest.raises(ValueError, match="not closed"):
        shape_features(trimesh.Trimesh(box.vertices, box.faces[1:], process=False))
    flipped = tet_f.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(ValueError, match="consistently wound"):
        shape_features((tet_v, flipped))
    # two tetrahedra glued along one edge: that edge has four faces
    v2 = np.vstack([tet_v, tet_v * [-1, -1, 1] + [0, 0, 0]])
    f2 = np.vstack([tet_f, tet_f[:, ::-1] + 4])
    v2[4], v2[7] = tet_v[0], tet_v[3]  # share vertices 0 and 3 (the z edge)
    f2[f2 == 4], f2[f2 == 7] = 0, 3
    with pytest.raises(ValueError, match="2-manifold"):
        shape_features(trimesh.Trimesh(v2, f2, process=False))
    flat = tet_v.copy()
    flat[3] = [0.3, 0.3, 0.0]
    with pytest.raises(ValueError, match="no volume|flat"):
        shape_features(trimesh.Trimesh(flat, tet_f, process=False))
    with pytest.raises(ValueError, match="NaN"):
        shape_features((np.where(tet_v == 1, np.nan, tet_v), tet_f))


def test_many_matches_one_at_a_time_and_reports_failures():
    ball = sphere_metaball(1.0)
    g = grain()
    avatars = AvatarSet(
        k=np.stack([np.r_[1.0, 0.0, 0.0], g.k, np.zeros(3)]),
        centers=np.stack([np.zeros((3, 3)), g.centers, np.zeros((3, 3))]),
        names=["ball", "grain", "empty"],
        scale=np.array([2.0, 1.0, 1.0]),
    )
    df = shape_features_many(avatars, resolution=RES, errors="nan")
    assert list(df.index) == ["ball", "grain", "empty"]
    assert list(df.columns) == [*FEATURES, "error"]
    # scale 2: the avatar is measured in physical size
    assert df.loc["ball", "V"] == pytest.approx(shape_features(ball, resolution=RES)["V"] * 8, rel=1e-3)
    assert df.loc["grain", "phi"] == pytest.approx(shape_features(g, resolution=RES)["phi"], rel=1e-9)
    assert np.isnan(df.loc["empty", "V"]) and "empty" in df.loc["empty", "error"]
    with pytest.raises(ValueError, match="particle 2"):
        shape_features_many(avatars, resolution=RES)
    with pytest.raises(ValueError, match="empty"):
        shape_features_many([])


@pytest.mark.slow
def test_many_in_worker_processes_matches_serial():
    items = [grain(), sphere_metaball(0.5)] * 20
    serial = shape_features_many(items, resolution=24)
    parallel = shape_features_many(items, resolution=24, workers=2)
    np.testing.assert_allclose(parallel.to_numpy(), serial.to_numpy(), rtol=1e-12)


def test_worker_tasks_need_neither_jax_nor_trimesh():
    """The avatars a feature worker is sent unpickle and measure without importing JAX or trimesh
    (each spawned worker would pay JAX's import, ~3 s CPU, for nothing)."""
    import pickle
    import subprocess
    import sys

    from mbgen.features import _items

    g = grain()
    items = _items(AvatarSet(k=g.k[None], centers=g.centers[None], names=["g"], scale=np.array([2.0])))
    code = (
        "import pickle, sys\n"
        "from mbgen.features import shape_features\n"
        f"items = pickle.loads({pickle.dumps(items)!r})\n"
        "print(shape_features(items[0], resolution=24)['V'])\n"
        "print(sorted(m for m in ('jax', 'trimesh', 'flax', 'pandas') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert float(out[0]) == pytest.approx(shape_features(Metaball(g.k * 4, g.centers * 2), resolution=24)["V"], rel=1e-9)
    assert out[1] == "[]"


DATA = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data"))
STONE = DATA / "stones-eesd20" / "meshes" / "18.stl"


@pytest.mark.skipif(not STONE.exists(), reason=f"real stone mesh not found at {STONE} (set MBGEN_DATA)")
def test_real_stone_shadow_against_raster_and_random_views():
    mesh = trimesh.load(STONE)
    f = shape_features(mesh, details=True)
    u = np.array([f["u_x"], f["u_y"], f["u_z"]])
    # independent reference: rasterise every projected triangle, 4x supersampled over 600 px,
    # and trace the coverage image's 0.5 contour (sub-pixel; a binary mask's perimeter would
    # overstate the length by ~5 % with its staircase)
    e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    p = mesh.vertices @ np.stack([e1, e2], axis=1)
    ss, n = 4, 600
    px = n * ss / np.ptp(p, axis=0).max()
    q = (p - p.min(axis=0)) * px + 2 * ss
    mask = np.zeros(((n + 5) * ss, (n + 5) * ss), bool)
    for tri in q[mesh.faces]:
        rr, cc = draw.polygon(tri[:, 1], tri[:, 0], mask.shape)
        mask[rr, cc] = True
    coverage = mask.reshape(n + 5, ss, n + 5, ss).mean(axis=(1, 3))
    outline = sum(np.hypot(*np.diff(c, axis=0).T).sum() for c in measure.find_contours(coverage, 0.5))
    assert f["A_p"] == pytest.approx(mask.sum() / px**2, rel=1e-3)
    assert f["P_p"] == pytest.approx(outline * ss / px, rel=1e-2)
    # no other view casts a larger shadow
    views = Rotation.random(40, random_state=0).apply([0.0, 0.0, 1.0])
    assert projected_area(mesh, views).max() <= f["A_p"] * (1 + 1e-4)
    assert 0.5 < f["phi"] < 1 and 0.5 < f["C"] < 1 and 0.3 < f["CSF"] < 1


def test_torus_shadow_has_a_hole():
    # seen along its axis a torus casts an annulus: area 4πRr, outline 2π(R+r) + 2π(R-r) = 4πR
    big, small = 2.0, 0.5
    torus = trimesh.creation.torus(major_radius=big, minor_radius=small, major_sections=128, minor_sections=64)
    f = shape_features(torus, details=True)
    assert f["A_p"] == pytest.approx(4 * math.pi * big * small, rel=0.01)
    assert f["P_p"] == pytest.approx(4 * math.pi * big, rel=0.01)
    assert abs(f["u_z"]) > 0.999
    assert f["V"] == pytest.approx(2 * math.pi**2 * big * small**2, rel=0.01)


def test_registry_is_the_one_table_of_features():
    from mbgen.features import PLOTTED, REGISTRY, feature_key, feature_label, feature_unit

    assert FEATURES == ("A", "V", "CSF", "Dn", "Ds", "Dns", "phi", "C")
    assert PLOTTED == ("phi", "C", "Dns", "CSF", "V", "A")  # the paper's panel order
    assert {f.key: f.dimension for f in REGISTRY} == {"A": 2, "V": 3, "CSF": 0, "Dn": 1, "Ds": 1, "Dns": 0, "phi": 0, "C": 0}
    assert feature_key("phi") == feature_key("sphericity") == "phi" and feature_key("corey") == "CSF"
    with pytest.raises(ValueError, match=r"cfg.x: unknown feature 'roundness'.*V \(volume\)"):
        feature_key("roundness", "cfg.x")
    assert (feature_unit("V", "mm"), feature_unit("Dn", "mm"), feature_unit("phi", "mm"), feature_unit("A", "")) == ("mm³", "mm", "", "")
    assert feature_label("A", "m") == r"surface area $A$ (m²)" and feature_label("C", "m") == r"circularity $C$"
    assert feature_label("L_s", "m") == "L_s"


def test_sphericities_are_shape_features_phi_without_the_shadow_search():
    rng = np.random.default_rng(4)
    k = rng.uniform(0.05, 0.3, (3, 6))
    c = rng.normal(0, 0.4, (3, 6, 3))
    desc = np.concatenate([k[..., None], c], axis=-1)
    phi = sphericities(desc, resolution=32)
    for i in range(3):
        assert phi[i] == shape_features(Metaball(k=k[i], centers=c[i]), resolution=32)["phi"]
    # one control point is a ball: its mesh's phi is 1 to the meshing error
    ball = sphericities(np.array([[[1.0, 0.0, 0.0, 0.0]]]))
    assert 0.97 < ball[0] < 1.0
    with pytest.raises(ValueError, match=r"\(N, n, 4\)"):
        sphericities(desc[0])
    with pytest.raises(ValueError, match="particle 1"):
        sphericities(np.stack([desc[0], np.zeros_like(desc[0])]))
    # errors="nan": the avatar that cannot be meshed gets NaN, the others their phi
    both = sphericities(np.stack([desc[0], np.zeros_like(desc[0])]), resolution=32, errors="nan")
    assert both[0] == phi[0] and np.isnan(both[1])
    # the area, volume and principal extents it is made of are shape_features' own A, V and L_s, L_i, L_l
    m = mesh_measures(desc, resolution=32)
    for i in range(3):
        f = shape_features(Metaball(k=k[i], centers=c[i]), resolution=32, details=True)
        np.testing.assert_allclose(m[i], [f["A"], f["V"], f["L_s"], f["L_i"], f["L_l"]], rtol=1e-12)
    assert np.isnan(mesh_measures(np.stack([desc[0], np.zeros_like(desc[0])]), resolution=32, errors="nan")[1]).all()


def test_mesh_measures_in_worker_processes_equal_one_process():
    # workers=2 shares the avatars with a spawned worker (more than one task of 16): the same rows in
    # the same order, the avatar that cannot be meshed NaN, or with errors="raise" named
    rng = np.random.default_rng(7)
    desc = np.concatenate([rng.uniform(0.05, 0.3, (40, 6, 1)), rng.normal(0, 0.4, (40, 6, 3))], axis=-1)
    desc[23] = 0.0
    serial = mesh_measures(desc, resolution=24, errors="nan")
    assert np.isnan(serial[23]).all() and np.isfinite(np.delete(serial, 23, axis=0)).all()
    np.testing.assert_array_equal(mesh_measures(desc, resolution=24, errors="nan", workers=2), serial)
    with pytest.raises(ValueError, match="particle 23"):
        mesh_measures(desc, resolution=24, workers=2)
    # with two that cannot be meshed, the first is named, once, though this process measures the
    # last task (particles 32-39) while the worker measures the first
    desc[39] = 0.0
    for workers in (1, 2):
        with pytest.raises(ValueError) as raised:
            mesh_measures(desc, resolution=24, workers=workers)
        assert str(raised.value).startswith("particle 23: ") and "particle 23: particle" not in str(raised.value)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        mesh_measures(desc, workers=0)
    # five tasks: this process takes them from the back while the worker starts up; after the error in
    # the last task (particle 78) it goes on with the earlier ones, and the first in order (50) is named
    many = np.concatenate([rng.uniform(0.05, 0.3, (80, 6, 1)), rng.normal(0, 0.4, (80, 6, 3))], axis=-1)
    many[50] = many[78] = 0.0
    with pytest.raises(ValueError) as raised:
        mesh_measures(many, resolution=24, workers=2)
    assert str(raised.value).startswith("particle 50: ")


def test_alongside_runs_the_callers_work_while_workers_measure_and_measures_what_it_returns():
    """`shape_features_alongside`: the caller's work runs once, in this process, while the spawned
    worker measures; both tables equal the one-process measurement, and an error in what it returned
    names that particle."""
    from mbgen.bench import bench_avatars
    from mbgen.features import shape_features_alongside

    opts = dict(resolution=12, directions=8, refine_evals=0, scanlines=16)
    first, extra = bench_avatars(40, n=8, rng=2), bench_avatars(20, n=8, rng=3)
    calls = []

    def alongside():
        calls.append(os.getpid())
        return extra

    a, b = shape_features_alongside(first, alongside, workers=2, **opts)
    assert calls == [os.getpid()]
    import pandas as pd

    pd.testing.assert_frame_equal(a, shape_features_many(first, **opts))
    serial = shape_features_many(extra, **opts)
    assert list(b.index) == list(range(20))
    np.testing.assert_array_equal(b.to_numpy(), serial.to_numpy())
    empty = Metaball(k=np.zeros(4), centers=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="particle 42"):  # 40 first, then the extras' third
        shape_features_alongside(first, lambda: [grain(), grain(), empty], workers=2, **opts)
