"""DEM export: round trips against closed forms, bad input, no partial output."""

from __future__ import annotations

import json

import meshio
import numpy as np
import pytest
import trimesh
from scipy.interpolate import RegularGridInterpolator
from scipy.spatial.transform import Rotation

from mbgen import AvatarSet, Metaball
from mbgen.io.export import (
    clump_spheres,
    export_avatars,
    read_metaball_file,
    signed_distance_grid,
    surface_mesh,
)
from mbgen.pipeline import write_manifest


@pytest.fixture(scope="module")
def avatars():
    """A sphere (one point, k = 1, scale 2: radius 2), a two-point blob, and a random 6-point blob."""
    rng = np.random.default_rng(3)
    n = 6
    k = np.zeros((3, n))
    c = np.zeros((3, n, 3))
    k[0, 0] = 1.0
    k[1, :2] = [1.0, 0.5]
    c[1, 1] = [1.1, 0.0, 0.0]
    k[2] = rng.uniform(0.1, 0.4, n)
    c[2] = rng.normal(0.0, 0.4, (n, 3))
    return AvatarSet(
        k=k, centers=c, names=["sphere", "pair", "blob/odd name"], units="mm",
        translation=[[10.0, 0, 0], [0, 20.0, 0], [0, 0, 30.0]], scale=[2.0, 1.0, 1.0],
    )


def _sphere_volume(r):
    return 4.0 / 3.0 * np.pi * r**3


@pytest.mark.parametrize("fmt", ["stl", "obj"])
def test_mesh_round_trip_volume(avatars, tmp_path, fmt):
    out = export_avatars(avatars, tmp_path / fmt, format=fmt, resolution=48)
    assert out["files"] == [f"sphere.{fmt}", f"pair.{fmt}", f"blob_odd_name.{fmt}"]
    sphere = trimesh.load(tmp_path / fmt / f"sphere.{fmt}", force="mesh")
    assert sphere.is_watertight
    assert sphere.volume == pytest.approx(_sphere_volume(2.0), rel=0.01)
    # the others against a fine mesh of the same avatar (no closed form)
    for i, name in [(1, "pair"), (2, "blob_odd_name")]:
        m = trimesh.load(tmp_path / fmt / f"{name}.{fmt}", force="mesh")
        ref = avatars[i].volume(resolution=128)
        assert m.is_watertight and m.volume == pytest.approx(ref, rel=0.01)
    manifest = json.loads((tmp_path / fmt / "export.json").read_text())
    assert manifest["units"] == "mm" and len(manifest["avatars"]) == 3


def test_scan_frame_puts_grains_back(avatars, tmp_path):
    export_avatars(avatars, tmp_path / "s", format="stl", resolution=32, frame="scan")
    sphere = trimesh.load(tmp_path / "s" / "sphere.stl", force="mesh")
    np.testing.assert_allclose(sphere.center_mass, [10.0, 0, 0], atol=0.02)


@pytest.mark.parametrize("fmt", ["vtk", "vtu"])
def test_vtk_round_trip(avatars, tmp_path, fmt):
    export_avatars(avatars, tmp_path / fmt, format=fmt, resolution=32)
    m = meshio.read(tmp_path / fmt / f"pair.{fmt}")
    tri = trimesh.Trimesh(m.points, m.cells_dict["triangle"])
    assert tri.is_watertight
    assert tri.volume == pytest.approx(avatars[1].volume(resolution=32), rel=1e-9)
    assert set(np.unique(m.cell_data["particle"][0])) == {1}


def test_metaball_file_reconstructs_the_field(avatars, tmp_path):
    export_avatars(avatars, tmp_path / "mb", format="metaball", resolution=48)
    txt = read_metaball_file(tmp_path / "mb" / "metaballs.txt")
    npz = read_metaball_file(tmp_path / "mb" / "metaballs.npz")
    assert [r["name"] for r in txt] == avatars.names and [len(r["metaK"]) for r in txt] == [1, 2, 6]
    rng = np.random.default_rng(0)
    for i, (rt, rn) in enumerate(zip(txt, npz)):
        np.testing.assert_allclose(rt["metaP"], rn["metaP"], rtol=0, atol=0)
        w, x, y, z = rt["quaternion"]
        R = Rotation.from_quat([x, y, z, w]).as_matrix()
        lab = rt["centre"] + rt["metaP"] @ R.T
        s = avatars.scale[i]
        original = Metaball(avatars.k[i] * s * s, avatars.centers[i] * s)
        pts = rng.normal(0.0, 1.0, (200, 3))
        np.testing.assert_allclose(Metaball(rt["metaK"], lab).field(pts), original.field(pts), rtol=1e-5)
    # the sphere: k = r² in physical units, centred at its control point, isotropic inertia 8π r⁵/15
    assert txt[0]["metaK"][0] == pytest.approx(4.0)
    np.testing.assert_allclose(txt[0]["inertia"], 8 * np.pi * 2.0**5 / 15, rtol=0.02)
    # the pair's long axis is the body x axis (smallest moment first)
    assert np.ptp(txt[1]["metaP"][:, 0]) == pytest.approx(1.1, rel=1e-6)


def test_level_set_zero_crossing_is_the_surface(avatars, tmp_path):
    export_avatars(avatars, tmp_path / "sdf", format="sdf", resolution=48, sdf_cells=32)
    for i, name in [(0, "sphere"), (2, "blob_odd_name")]:
        with np.load(tmp_path / "sdf" / f"{name}.npz") as z:
            phi, origin, h = z["phi"], z["origin"], float(z["spacing"])
        axes = [origin[d] + h * np.arange(phi.shape[d]) for d in range(3)]
        interp = RegularGridInterpolator(axes, phi)
        s = avatars.scale[i]
        fine = Metaball(avatars.k[i] * s * s, avatars.centers[i] * s).mesh(96)
        assert np.abs(interp(fine.vertices)).max() < 0.25 * h  # zero crossing within a grid spacing
        assert phi.min() < 0 < phi.max()
    # closed form: sphere of radius 2, phi = |x| - 2 everywhere on the grid
    with np.load(tmp_path / "sdf" / "sphere.npz") as z:
        phi, origin, h = z["phi"], z["origin"], float(z["spacing"])
    axes = [origin[d] + h * np.arange(phi.shape[d]) for d in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    np.testing.assert_allclose(phi, np.linalg.norm(X, axis=-1) - 2.0, atol=0.2 * h)


def test_clump_volume_error_reported_and_bounded(avatars, tmp_path):
    out = export_avatars(avatars, tmp_path / "cl", format="clump", resolution=32, clump_max_error=0.25)
    errors = [a["volume_error"] for a in out["avatars"]]
    assert all(-0.25 <= e <= 0 for e in errors)
    assert out["summary"]["clump_volume_error_max_abs"] == pytest.approx(max(abs(e) for e in errors))
    # a sphere is one sphere of its own radius
    assert out["avatars"][0]["spheres"] == 1
    rows = np.loadtxt(tmp_path / "cl" / "sphere.txt", ndmin=2)
    np.testing.assert_allclose(rows[0], [0, 0, 0, 2.0], atol=0.02)
    table = (tmp_path / "cl" / "clumps.csv").read_text().splitlines()
    assert table[0] == "name,spheres,volume,clump_volume,volume_error" and len(table) == 4


def test_clump_refuses_an_unmet_bound():
    mb = Metaball(np.array([1.0, 0.5]), np.array([[0.0, 0, 0], [1.1, 0, 0]]))
    with pytest.raises(ValueError, match="still has volume error"):
        clump_spheres(mb, cells=32, max_error=0.02, max_spheres=3, resolution=32)


def test_signed_distance_sign_convention():
    mb = Metaball(np.array([1.0]), np.zeros((1, 3)))
    phi, origin, h = signed_distance_grid(mb, cells=16, padding=2, resolution=32)
    centre = tuple(s // 2 for s in phi.shape)
    assert phi[centre] == pytest.approx(-1.0, abs=0.02) and phi[0, 0, 0] > 0


def test_unknown_format(avatars, tmp_path):
    with pytest.raises(ValueError, match="format 'ply' is unknown"):
        export_avatars(avatars, tmp_path / "x", format="ply")
    assert not any(tmp_path.iterdir())


def test_resolution_too_coarse(avatars, tmp_path):
    with pytest.raises(ValueError, match="too coarse"):
        export_avatars(avatars, tmp_path / "x", format="stl", resolution=4)
    assert not any(tmp_path.iterdir())


def test_existing_output_is_refused_unless_overwrite(avatars, tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="already exists"):
        export_avatars(avatars, target, format="metaball", resolution=16)
    assert (target / "keep.txt").read_text() == "mine"
    export_avatars(avatars, target, format="metaball", resolution=16, overwrite=True)
    assert sorted(p.name for p in target.iterdir()) == ["export.json", "metaballs.npz", "metaballs.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temporary or old folder left


def test_failure_midway_leaves_nothing(tmp_path):
    # the second avatar's solid is empty: meshing fails after the first was written
    av = AvatarSet(k=np.array([[1.0], [0.0]]), centers=np.zeros((2, 1, 3)))
    with pytest.raises(ValueError, match="avatar_00001"):
        export_avatars(av, tmp_path / "out", format="stl", resolution=16)
    assert not any(tmp_path.iterdir())


def test_surface_mesh_names_the_avatar():
    with pytest.raises(ValueError, match="grain7"):
        surface_mesh(Metaball(np.zeros(2), np.zeros((2, 3))), resolution=16, name="grain7")


def _finished(run_dir, stage, avatars, name):
    (run_dir / stage).mkdir(parents=True)
    avatars.save(run_dir / stage / name)
    write_manifest(run_dir, stage)
def test_export_stage_reads_clones_and_parents(avatars, tmp_path):
    from mbgen.config import AppConfig
    from mbgen.pipeline import run_stage

    cfg = AppConfig(progress=False)
    cfg.export.format = ["stl", "clump"]
    cfg.export.which = "both"
    cfg.export.resolution = 16
    _finished(tmp_path, "generate", avatars, "clones.npz")
    _finished(tmp_path, "serialize", avatars, "avatars.npz")
    metrics = run_stage(cfg, tmp_path, "export")
    for w in ("clones", "parents"):
        assert (tmp_path / "export" / w / "stl" / "pair.stl").exists()
        assert metrics[f"{w}/clump/count"] == 3.0
        bound = cfg.export.clump.max_volume_error
        assert -bound <= metrics[f"{w}/clump/clump_volume_error_mean"] <= 0
    # a second run into the same folders is refused unless overwrite
    with pytest.raises(FileExistsError):
        run_stage(cfg, tmp_path, "export")
    cfg.export.overwrite = True
    cfg.export.format = "stl"
    run_stage(cfg, tmp_path, "export")
