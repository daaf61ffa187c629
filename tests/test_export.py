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
    body_frame_grain,
    clump_spheres,
    convert_units,
    export_avatars,
    read_metaball_file,
    signed_distance_grid,
    surface_mesh,
)
from mbgen.pipeline import write_manifest

from export_helpers import three_avatars


@pytest.fixture(scope="module")
def avatars():
    return three_avatars(["sphere", "pair", "blob/odd name"],
                         translation=[[10.0, 0, 0], [0, 20.0, 0], [0, 0, 30.0]])


def _sphere_volume(r):
    return 4.0 / 3.0 * np.pi * r**3


@pytest.mark.parametrize("fmt", ["stl", "obj"])
def test_mesh_round_trip_volume(avatars, tmp_path, fmt):
    out = export_avatars(avatars, tmp_path / fmt, format=fmt, resolution=48, units="mm")
    assert out["files"][:3] == [f"sphere.{fmt}", f"pair.{fmt}", f"blob_odd_name.{fmt}"]
    sphere = trimesh.load(tmp_path / fmt / f"sphere.{fmt}", force="mesh")
    assert sphere.is_watertight
    assert sphere.volume == pytest.approx(_sphere_volume(2.0), rel=0.01)
    # the others against a fine mesh of the same avatar (no closed form)
    for i, name in [(1, "pair"), (2, "blob_odd_name")]:
        m = trimesh.load(tmp_path / fmt / f"{name}.{fmt}", force="mesh")
        ref = avatars[i].volume(resolution=128)
        assert m.is_watertight and m.volume == pytest.approx(ref, rel=0.01)
    manifest = json.loads((tmp_path / fmt / "export.json").read_text())
    assert manifest["units"] == "mm" and len(manifest["avatars"]) == 3 and manifest["frame"] == "body"
    raw = (tmp_path / fmt / f"pair.{fmt}").read_bytes()
    head = raw[:80] if fmt == "stl" else raw.split(b"\n", 1)[0]
    assert b"lengths in mm" in head and b"body frame" in head


def test_scan_frame_puts_grains_back(avatars, tmp_path):
    export_avatars(avatars, tmp_path / "s", format="stl", resolution=32, frame="scan", units="mm")
    sphere = trimesh.load(tmp_path / "s" / "sphere.stl", force="mesh")
    np.testing.assert_allclose(sphere.center_mass, [10.0, 0, 0], atol=0.02)
    # clump lists too; the DEM templates stay in the body frame whatever `frame` says
    export_avatars(avatars, tmp_path / "c", format="clump", resolution=24, frame="scan", units="mm")
    np.testing.assert_allclose(np.loadtxt(tmp_path / "c" / "sphere.txt", ndmin=2)[0, :3], [10.0, 0, 0], atol=0.05)
    assert "scan frame" in (tmp_path / "c" / "sphere.txt").read_text()
    out = export_avatars(avatars, tmp_path / "m", format="metaball", resolution=24, frame="scan", units="mm")
    assert out["frame"] == "body"
    np.testing.assert_allclose(read_metaball_file(tmp_path / "m" / "metaballs.txt")[0]["metaP"][0], 0.0, atol=1e-6)  # not at (10, 0, 0)


@pytest.mark.parametrize("fmt", ["vtk", "vtu"])
def test_vtk_round_trip(avatars, tmp_path, fmt):
    export_avatars(avatars, tmp_path / fmt, format=fmt, resolution=32, units="mm")
    m = meshio.read(tmp_path / fmt / f"pair.{fmt}")
    tri = trimesh.Trimesh(m.points, m.cells_dict["triangle"])
    assert tri.is_watertight
    assert tri.volume == pytest.approx(avatars[1].volume(resolution=32), rel=1e-9)
    assert set(np.unique(m.cell_data["particle"][0])) == {1}


def test_metaball_file_reconstructs_the_field(avatars, tmp_path):
    export_avatars(avatars, tmp_path / "mb", format="metaball", resolution=48, units="mm")
    txt = read_metaball_file(tmp_path / "mb" / "metaballs.txt")
    npz = read_metaball_file(tmp_path / "mb" / "metaballs.npz")
    assert [r["name"] for r in txt] == avatars.names and [len(r["metaK"]) for r in txt] == [1, 2, 6]
    rng = np.random.default_rng(0)
    for i, (rt, rn) in enumerate(zip(txt, npz)):
        np.testing.assert_allclose(rt["metaP"], rn["metaP"], rtol=0, atol=0)
        w, x, y, z = rt["quaternion"]
        R = Rotation.from_quat([x, y, z, w]).as_matrix()
        lab = rt["centre"] + rt["metaP"] @ R.T  # body frame -> scan
        original = avatars.in_scan_frame(i)
        pts = rng.normal(0.0, 1.0, (200, 3))
        np.testing.assert_allclose(Metaball(rt["metaK"], lab).field(pts), original.field(pts), rtol=1e-5)
    # the sphere: k = r² in physical units, centred at its control point, isotropic inertia 8π r⁵/15
    assert txt[0]["metaK"][0] == pytest.approx(4.0)
    np.testing.assert_allclose(txt[0]["inertia"], 8 * np.pi * 2.0**5 / 15, rtol=0.02)
    # the pair's long axis is the body x axis (smallest moment first)
    assert np.ptp(txt[1]["metaP"][:, 0]) == pytest.approx(1.1, rel=1e-6)


def test_level_set_zero_crossing_is_the_surface(avatars, tmp_path):
    export_avatars(avatars, tmp_path / "sdf", format="sdf", resolution=48, sdf_cells=32, units="mm")
    for i, name in [(0, "sphere"), (2, "blob_odd_name")]:
        with np.load(tmp_path / "sdf" / f"{name}.npz") as z:
            phi, origin, h = z["phi"], z["origin"], float(z["spacing"])
            assert "body frame" in str(z["frame"]) and str(z["units"]) == "mm"
        axes = [origin[d] + h * np.arange(phi.shape[d]) for d in range(3)]
        interp = RegularGridInterpolator(axes, phi)
        fine = body_frame_grain(avatars, i, resolution=48).body.mesh(96)
        assert np.abs(interp(fine.vertices)).max() < 0.25 * h  # zero crossing within a grid spacing
        assert phi.min() < 0 < phi.max()
    # closed form: sphere of radius 2, phi = |x| - 2 everywhere on the grid
    with np.load(tmp_path / "sdf" / "sphere.npz") as z:
        phi, origin, h = z["phi"], z["origin"], float(z["spacing"])
    axes = [origin[d] + h * np.arange(phi.shape[d]) for d in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    np.testing.assert_allclose(phi, np.linalg.norm(X, axis=-1) - 2.0, atol=0.2 * h)


def test_clump_bounds_met_and_reported(avatars, tmp_path):
    out = export_avatars(avatars, tmp_path / "cl", format="clump", resolution=32, units="mm")
    for a in out["avatars"]:
        assert a["within_bounds"] and abs(a["volume_error"]) <= 0.03 and a["inertia_error"] <= 0.05
    assert out["clumps_out_of_bounds"] == [] and out["summary"]["clumps_out_of_bounds"] == 0
    # a sphere is one sphere of its own radius, about its centre of mass
    assert out["avatars"][0]["spheres"] == 1
    rows = np.loadtxt(tmp_path / "cl" / "sphere.txt", ndmin=2)
    np.testing.assert_allclose(rows[0], [0, 0, 0, 2.0], atol=0.05)
    head = (tmp_path / "cl" / "pair.txt").read_text().splitlines()[:3]
    assert "in mm" in head[0] and "body frame" in head[1] and "within bounds: yes" in head[2]
    table = (tmp_path / "cl" / "clumps.csv").read_text().splitlines()
    assert table[0].startswith("name,spheres,volume,solid_volume,clump_volume,volume_error,inertia_error") and len(table) == 4


def _union_volume_and_moments(centres, radii, spacing):
    """The spheres' union measured independently on a grid of its own (cell centres)."""
    lo, hi = (centres - radii[:, None]).min(0), (centres + radii[:, None]).max(0)
    axes = [np.arange(lo[d], hi[d], spacing) + spacing / 2 for d in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.zeros(len(X), dtype=bool)
    for c, r in zip(centres, radii):
        inside |= np.sum((X - c) ** 2, axis=1) <= r * r
    p = X[inside]
    r = p - p.mean(0)
    second = r.T @ r * spacing**3
    return inside.sum() * spacing**3, np.linalg.eigvalsh(np.trace(second) * np.eye(3) - second)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clump_of_a_random_grain_meets_3_percent_measured_independently(seed):
    rng = np.random.default_rng(seed)
    mb = Metaball(rng.uniform(0.05, 0.2, 10), rng.normal(0.0, 0.35, (10, 3)) * [1.0, 0.7, 0.5])
    grain = body_frame_grain(AvatarSet(k=mb.k[None], centers=mb.centers[None]), 0, resolution=48)
    centres, radii, rep = clump_spheres(grain.body, mesh=grain.mesh, resolution=48)
    assert rep["within_bounds"] and abs(rep["volume_error"]) <= 0.03 and rep["inertia_error"] <= 0.05
    # the union, not the sum of the spheres: overlaps count once
    vol, moments = _union_volume_and_moments(centres, radii, rep["spacing"] * 0.7)
    assert vol == pytest.approx(rep["clump_volume"], rel=0.01)
    assert np.sum(4 / 3 * np.pi * radii**3) > 1.02 * vol or len(radii) == 1
    # against the solid's own mesh (marching cubes, a different measurement): still within the bounds,
    # with a margin of 1 % for the two discretisations
    assert abs(vol / grain.volume - 1) <= 0.04
    assert np.max(np.abs(moments / grain.moments - 1)) <= 0.06


def test_clump_that_misses_its_bound_is_flagged_not_fatal(avatars, tmp_path, caplog):
    mb = Metaball(np.array([1.0, 0.5]), np.array([[0.0, 0, 0], [1.1, 0, 0]]))
    _, radii, rep = clump_spheres(mb, cells=32, max_inertia_error=0.001, max_spheres=2, resolution=32)
    assert len(radii) == 2 and not rep["within_bounds"] and rep["inertia_error"] > 0.001
    with caplog.at_level("WARNING", logger="mbgen.io.export"):
        out = export_avatars(avatars, tmp_path / "cl", format="clump", resolution=32, clump_max_spheres=1)
    assert "pair" in out["clumps_out_of_bounds"] and "sphere" not in out["clumps_out_of_bounds"]
    assert any("'pair'" in r.getMessage() and "misses its bounds" in r.getMessage() for r in caplog.records)
    assert (tmp_path / "cl" / "pair.txt").exists()  # written, and flagged in its header and the table
    assert "within bounds: NO" in (tmp_path / "cl" / "pair.txt").read_text()
    pair_row = next(ln for ln in (tmp_path / "cl" / "clumps.csv").read_text().splitlines() if ln.startswith("pair,"))
    assert pair_row.endswith(",False")


def test_units_are_si_by_default_and_converted(avatars, tmp_path):
    out = export_avatars(avatars, tmp_path / "m", format="metaball", resolution=32)
    assert out["units"] == "m"
    rec = read_metaball_file(tmp_path / "m" / "metaballs.txt")[0]
    assert rec["units"] == "m" and rec["metaK"][0] == pytest.approx(4.0e-6)  # (2 mm)² in m²
    um = convert_units(avatars, "um")
    assert um.units == "um" and um.scale[0] == pytest.approx(2000.0) and um.translation[0, 0] == pytest.approx(1e4)
    with pytest.raises(ValueError, match="cannot convert the avatars' unit 'voxel'"):
        convert_units(AvatarSet(k=avatars.k, centers=avatars.centers, units="voxel"), "m")
    assert convert_units(AvatarSet(k=avatars.k, centers=avatars.centers, units="voxel"), "voxel").units == "voxel"


def _read_csv(path):
    import csv

    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_grain_table_has_mass_properties_in_si(avatars, tmp_path):
    export_avatars(avatars, tmp_path / "g", format="stl", resolution=48, density=2500.0)
    rows = _read_csv(tmp_path / "g" / "grains.csv")
    assert [r["name"] for r in rows] == avatars.names
    s = rows[0]  # sphere of radius 2 mm at (10, 0, 0) mm
    r = 2e-3
    vol = _sphere_volume(r)
    assert float(s["volume_m3"]) == pytest.approx(vol, rel=0.01)
    assert float(s["mass_kg"]) == pytest.approx(2500.0 * float(s["volume_m3"]), rel=1e-12)
    assert float(s["equivalent_diameter_m"]) == pytest.approx(2 * r, rel=0.005)
    np.testing.assert_allclose([float(s[k]) for k in ("x_m", "y_m", "z_m")], [0.01, 0, 0], atol=2e-5)
    for k in ("I1_kg_m2", "I2_kg_m2", "I3_kg_m2"):
        assert float(s[k]) == pytest.approx(0.4 * 2500.0 * vol * r * r, rel=0.02)
    q = np.array([float(s[k]) for k in ("qw", "qx", "qy", "qz")])
    assert np.linalg.norm(q) == pytest.approx(1.0)
    dist = _read_csv(tmp_path / "g" / "size_distribution.csv")
    assert sum(int(b["count"]) for b in dist) == 3
    assert sum(float(b["mass_fraction"]) for b in dist) == pytest.approx(1.0)
    assert float(dist[-1]["passing_mass_fraction"]) == pytest.approx(1.0)
    total = sum(float(r["mass_kg"]) for r in rows)
    assert float(dist[-1]["mass_fraction"]) == pytest.approx(float(s["mass_kg"]) / total)  # the sphere is the largest


def test_select_first_indices_and_feature_range(avatars, tmp_path):
    out = export_avatars(avatars, tmp_path / "a", format="metaball", resolution=24, select={"first": 2})
    assert [a["name"] for a in out["avatars"]] == ["sphere", "pair"]
    out = export_avatars(avatars, tmp_path / "b", format="metaball", resolution=24, select={"indices": [2, 0]})
    assert [a["name"] for a in out["avatars"]] == ["blob/odd name", "sphere"] and [a["index"] for a in out["avatars"]] == [2, 0]
    out = export_avatars(avatars, tmp_path / "c", format="metaball", resolution=24,
                         select={"feature": "Dn", "range": [3.5e-3, 4.5e-3]})  # metres: only the 4 mm sphere
    assert [a["name"] for a in out["avatars"]] == ["sphere"]
    with pytest.raises(ValueError, match="out of range"):
        export_avatars(avatars, tmp_path / "d", format="stl", resolution=24, select={"indices": [5]})
    with pytest.raises(ValueError, match="go together"):
        export_avatars(avatars, tmp_path / "e", format="stl", resolution=24, select={"feature": "phi"})
    with pytest.raises(ValueError, match="no avatar left"):
        export_avatars(avatars, tmp_path / "f", format="stl", resolution=24, select={"feature": "V", "range": [1.0, 2.0]})
    assert not (tmp_path / "d").exists() and not (tmp_path / "f").exists()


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
    assert sorted(p.name for p in target.iterdir()) == [
        "export.json", "grains.csv", "metaballs.npz", "metaballs.txt", "size_distribution.csv"]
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
    cfg.export.select.indices = [0, 1, 2]
    metrics = run_stage(cfg, tmp_path, "export")
    for w in ("clones", "parents"):
        assert (tmp_path / "export" / w / "stl" / "pair.stl").exists()
        assert metrics[f"{w}/clump/count"] == 3.0
        assert abs(metrics[f"{w}/clump/clump_volume_error_max_abs"]) <= cfg.export.clump.max_volume_error
        assert metrics[f"{w}/clump/clump_inertia_error_max"] <= cfg.export.clump.max_inertia_error
        assert (tmp_path / "export" / w / "clump" / "grains.csv").exists()
    # a second run into the same folders is refused unless overwrite
    with pytest.raises(FileExistsError):
        run_stage(cfg, tmp_path, "export")
    cfg.export.overwrite = True
    cfg.export.format = "stl"
    run_stage(cfg, tmp_path, "export")


def test_clump_shape_bound_adds_spheres():
    rng = np.random.default_rng(5)
    mb = Metaball(rng.uniform(0.05, 0.2, 10), rng.normal(0.0, 0.35, (10, 3)) * [1.0, 0.7, 0.5])
    grain = body_frame_grain(AvatarSet(k=mb.k[None], centers=mb.centers[None]), 0, resolution=32)
    _, loose, rep0 = clump_spheres(grain.body, mesh=grain.mesh, check_cells=48, cells=24)
    _, tight, rep1 = clump_spheres(grain.body, mesh=grain.mesh, check_cells=48, cells=24, min_iou=0.93)
    assert rep1["within_bounds"] and rep1["iou"] >= 0.93 and len(tight) > len(loose)
    assert rep0["within_bounds"] and rep0["iou"] < rep1["iou"]
