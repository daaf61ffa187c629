import numpy as np
import pytest
import tifffile
import trimesh
from scipy.io import savemat

from mbgen import GrainSet, load_grains
from mbgen.io.grains import grain_size, grains_from_labels
from mbgen.io.volumes import read_volume


def _labels():
    lab = np.zeros((40, 40, 40), np.uint16)
    zz, yy, xx = np.mgrid[:40, :40, :40]
    lab[(zz - 12) ** 2 + (yy - 12) ** 2 + (xx - 12) ** 2 <= 64] = 1
    lab[(zz - 28) ** 2 + (yy - 26) ** 2 + (xx - 27) ** 2 <= 81] = 2
    return lab


def test_mesh_file(tmp_path):
    path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=2.0).export(path)
    (g,) = load_grains(path, max_points=500, scale=10.0, units="mm")
    assert g.name == "ball" and g.units == "mm" and g.points.shape == (500, 3)
    np.testing.assert_allclose(np.linalg.norm(g.points, axis=1), 20.0, rtol=0.02)
    assert g.mesh.is_watertight and abs(g.mesh.volume / (4 / 3 * np.pi * 20**3) - 1) < 0.03
    # sampled normals point outwards
    assert np.all(np.sum(g.normals * g.points, axis=1) > 0)


@pytest.mark.parametrize("ext", [".xyz", ".npy"])
def test_point_cloud_files(tmp_path, rng, ext):
    pts = rng.normal(size=(300, 3))
    path = tmp_path / f"c{ext}"
    np.savetxt(path, pts) if ext == ".xyz" else np.save(path, pts)
    (g,) = load_grains(path)
    np.testing.assert_allclose(g.points, pts)
    assert g.mesh is None


@pytest.mark.parametrize("ext", [".tif", ".npy", ".mat"])
def test_labelled_volume(tmp_path, ext):
    lab = _labels()
    path = tmp_path / f"labels{ext}"
    if ext == ".tif":
        tifffile.imwrite(path, lab)
    elif ext == ".npy":
        np.save(path, lab)
    else:
        savemat(path, {"labels": lab})
    grains = load_grains(path, voxel_size=0.5, units="mm", min_voxels=50)
    assert [g.name for g in grains] == ["labels_00001", "labels_00002"]
    v = [g.mesh.volume for g in grains]
    # marching cubes of a binary mask loses a little volume at the voxel corners
    np.testing.assert_allclose(v, [(lab == 1).sum() * 0.125, (lab == 2).sum() * 0.125], rtol=0.08)
    np.testing.assert_allclose(grains[0].mesh.centroid, [6, 6, 6], atol=0.1)


def _ascii_ply(path, pts, nrm, rows=None):
    head = ["ply", "format ascii 1.0", "comment scanner export", f"element vertex {len(pts)}",
            *(f"property float {a}" for a in ("x", "y", "z", "nx", "ny", "nz")), "property uchar red", "end_header"]
    body = [" ".join(f"{v:.17g}" for v in (*p, *n)) + " 200" for p, n in zip(pts, nrm)]
    path.write_text("\n".join(head + body[:rows]) + "\n")


def test_ascii_ply_cloud_keeps_float64(tmp_path, rng):
    # metres a few metres from the origin, as the eesd stones: float32 would round them to ~2e-7
    pts = rng.normal(size=(200, 3)) * 0.05 + [3.77172753293347, 1.63130704683055, -0.36986070025833]
    nrm = rng.normal(size=(200, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    _ascii_ply(tmp_path / "stone.ply", pts, nrm)
    (g,) = load_grains(tmp_path / "stone.ply")
    assert g.points.dtype == np.float64 and g.mesh is None
    np.testing.assert_array_equal(g.points, pts)
    np.testing.assert_allclose(g.normals, nrm, atol=1e-12)
    _ascii_ply(tmp_path / "cut.ply", pts, nrm, rows=150)
    with pytest.raises(ValueError, match="cut.ply.*200 vertices"):
        load_grains(tmp_path / "cut.ply")


def test_folder_sorted_naturally(tmp_path, rng):
    for i in (10, 2, 1):
        np.save(tmp_path / f"{i}.npy", rng.normal(size=(50, 3)))
    assert [g.name for g in load_grains(tmp_path)] == ["1", "2", "10"]


def test_real_stones(shared_data):
    grains = load_grains(shared_data / "stones-eesd20")
    assert len(grains) == 20
    sizes = [np.ptp(g.points, axis=0).max() for g in grains]
    # the stones are 8 to 21 cm long (data README), coordinates in metres
    assert 0.07 < min(sizes) and max(sizes) < 0.23
    assert all(g.normals is not None for g in grains)
    meshes = load_grains(shared_data / "stones-eesd20" / "meshes")
    assert len(meshes) == 8 and all(g.mesh.is_watertight for g in meshes)


def test_grain_set_round_trip(tmp_path):
    grains = grains_from_labels(_labels(), 1.0, units="um", min_voxels=10)
    gs = GrainSet(grains, source="test", units="um")
    back = GrainSet.load(gs.save(tmp_path / "grains.npz"))
    assert len(back) == 2 and back.units == "um"
    for a, b in zip(gs, back):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
        assert b.mesh.is_watertight


def test_missing_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing_here"):
        load_grains(tmp_path / "nothing_here")


def test_truncated_ply(tmp_path):
    path = tmp_path / "cut.ply"
    trimesh.creation.icosphere().export(path)
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(ValueError, match="cut.ply"):
        load_grains(path)


def test_mesh_with_nan_vertices(tmp_path):
    m = trimesh.creation.icosphere()
    v = m.vertices.copy()
    v[3] = np.nan
    path = tmp_path / "nan.obj"
    trimesh.Trimesh(v, m.faces, process=False).export(path)
    with pytest.raises(ValueError, match="nan.obj.*NaN"):
        load_grains(path)


def test_open_mesh(tmp_path):
    m = trimesh.creation.icosphere()
    path = tmp_path / "open.stl"
    trimesh.Trimesh(m.vertices, m.faces[:-5]).export(path)
    with pytest.raises(ValueError, match="open.stl.*not closed"):
        load_grains(path)


def test_empty_point_cloud(tmp_path):
    path = tmp_path / "empty.xyz"
    path.write_text("")
    with pytest.raises(ValueError, match="empty.xyz.*no points"):
        load_grains(path)


def test_nan_points(tmp_path):
    pts = np.ones((10, 3))
    pts[4, 1] = np.nan
    path = tmp_path / "nanpts.npy"
    np.save(path, pts)
    with pytest.raises(ValueError, match="nanpts.npy.*NaN"):
        load_grains(path)


def test_raw_volume_size_checked(tmp_path):
    path = tmp_path / "v.raw"
    np.zeros((4, 5, 6), np.uint16).tofile(path)
    assert read_volume(path, raw_shape=(4, 5, 6), raw_dtype="uint16").shape == (4, 5, 6)
    with pytest.raises(ValueError, match="v.raw.*bytes"):
        read_volume(path, raw_shape=(4, 5, 7), raw_dtype="uint16")


def test_greyscale_is_not_a_label_volume(tmp_path):
    path = tmp_path / "grey.npy"
    np.save(path, np.random.default_rng(0).random((10, 10, 10)))
    with pytest.raises(ValueError, match="grey.npy.*integers"):
        load_grains(path)


def test_dataset_config_attaches_truth_meshes(shared_data):
    from omegaconf import OmegaConf

    from mbgen.io.datasets import load_dataset

    data = OmegaConf.create(
        dict(name="cobble_20", source="clouds", path=str(shared_data / "stones-eesd20"), units="m", voxel_size=1.0,
             min_voxels=100, seed=0, max_points=20000, truth_meshes=str(shared_data / "stones-eesd20" / "meshes"))
    )
    gs = load_dataset(data)
    assert len(gs) == 20
    with_truth = [g.name for g in gs if g.mesh is not None]
    assert with_truth == ["2", "3", "9", "10", "15", "18", "19", "20"]
    g = next(g for g in gs if g.name == "2")
    # the cloud lies on the closed mesh's surface (same placement): 90 % of points within 1 mm
    # of it (a few scanned points, up to ~1.2 cm off, lie where the closed mesh was filled in)
    import trimesh

    _, dist, _ = trimesh.proximity.closest_point(g.mesh, g.points[::20])
    assert np.percentile(dist, 90) < 1e-3


def test_dataset_without_path(tmp_path):
    from omegaconf import OmegaConf

    from mbgen.io.datasets import load_dataset

    data = OmegaConf.create(dict(name="mine", source="meshes", path=None, units="m", voxel_size=1.0, min_voxels=1, seed=0, max_points=10))
    with pytest.raises(ValueError, match="data.path is required"):
        load_dataset(data)


def _sliver():
    """Two triangles, an open surface: the kind of stray piece a scanner export leaves beside a grain."""
    return trimesh.Trimesh([[3, 0, 0], [4, 0, 0], [3, 1, 0], [4, 1, 0.1]], [[0, 1, 2], [1, 3, 2]])


def _folder_with_a_bad_mesh(tmp_path):
    for i in (1, 2):
        trimesh.creation.icosphere(2, radius=1.0 + 0.1 * i).export(tmp_path / f"{i}.stl")
    trimesh.util.concatenate([trimesh.creation.icosphere(2), _sliver()]).export(tmp_path / "3.stl")
    return tmp_path


def test_one_bad_mesh_fails_naming_it_and_the_ways_out(tmp_path):
    folder = _folder_with_a_bad_mesh(tmp_path)
    with pytest.raises(ValueError, match=r"3.stl: mesh is not closed.*data.on_error=skip.*data.repair=largest_component"):
        load_grains(folder, units="mm")


def test_on_error_skip_names_the_bad_file_and_reads_the_rest(tmp_path):
    folder = _folder_with_a_bad_mesh(tmp_path)
    skipped = []
    with pytest.warns(UserWarning, match=r"3.stl: skipped \(data.on_error=skip\): mesh is not closed"):
        grains = load_grains(folder, units="mm", on_error="skip", skipped=skipped)
    assert [g.name for g in grains] == ["1", "2"]
    assert skipped == [(str(folder / "3.stl"), "mesh is not closed (not watertight); a grain must be a closed surface")]
    (folder / "1.stl").unlink()
    (folder / "2.stl").unlink()
    with pytest.warns(UserWarning), pytest.raises(ValueError, match="no grain is left: all 1 files were skipped"):
        load_grains(folder, units="mm", on_error="skip")


def test_repair_keeps_the_largest_closed_piece(tmp_path):
    ball = trimesh.creation.icosphere(3, radius=1.0)
    far = trimesh.creation.icosphere(1, radius=0.2)
    far.apply_translation((5, 0, 0))
    trimesh.util.concatenate([ball, _sliver(), far]).export(tmp_path / "messy.stl")
    with pytest.warns(UserWarning, match=r"messy.stl: data.repair=largest_component kept the largest closed piece "
                                         r"\(1280 faces\) and dropped 1 open piece \(2 faces\) and 1 separate closed solid"):
        (g,) = load_grains(tmp_path / "messy.stl", units="mm", repair="largest_component")
    assert g.mesh.is_watertight and g.mesh.volume == pytest.approx(ball.volume)
    # cavities are not "extra pieces": outer_shell drops them with a note, as without repair
    cavity = trimesh.creation.icosphere(2, radius=0.4)
    cavity.invert()
    trimesh.util.concatenate([ball, cavity]).export(tmp_path / "hollow.stl")
    (g,) = load_grains(tmp_path / "hollow.stl", units="mm", repair="largest_component")
    assert "1 inner shell" in g.truth_note
    # a holed surface has no closed piece to keep
    trimesh.Trimesh(ball.vertices, ball.faces[:-5]).export(tmp_path / "holed.stl")
    with pytest.raises(ValueError, match="holed.stl: no closed piece to keep .* does not fill holes"):
        load_grains(tmp_path / "holed.stl", units="mm", repair="largest_component")


def test_inverted_normals_are_fixed_and_named(tmp_path):
    ball = trimesh.creation.icosphere(3, radius=1.0)
    inside_out = ball.copy()
    inside_out.invert()
    inside_out.export(tmp_path / "inside_out.stl")
    with pytest.warns(UserWarning, match="inside_out.stl: the mesh's faces point inward .*re-wound outward"):
        (g,) = load_grains(tmp_path / "inside_out.stl", units="mm")
    assert g.mesh.volume == pytest.approx(ball.volume)
    faces = ball.faces.copy()
    faces[:10] = faces[:10, ::-1]
    trimesh.Trimesh(ball.vertices, faces, process=False).export(tmp_path / "patchy.stl")
    with pytest.warns(UserWarning, match="patchy.stl: 10 of 1280 faces were wound against their neighbours"):
        (g,) = load_grains(tmp_path / "patchy.stl", units="mm")
    assert g.mesh.is_winding_consistent and g.mesh.volume == pytest.approx(ball.volume)


def test_units_are_checked():
    with pytest.raises(ValueError, match="unknown length unit 'furlongs'; use one of m, cm, mm, um"):
        load_grains(".", units="furlongs")


def test_implausible_sizes_are_named_with_the_hint(tmp_path):
    # a 0.2 m stone written in metres, read as if in mm: 0.2 mm would be sand, 0.0002 mm is nothing
    trimesh.creation.icosphere(2, radius=0.1e-3).export(tmp_path / "stone.stl")
    with pytest.warns(UserWarning, match=r"1 of 1 grains have a size implausible .*data.units=mm .*stone.stl "
                                         r"\(0.000198 mm\).*data.scale"):
        load_grains(tmp_path, units="mm")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (g,) = load_grains(tmp_path, units="m", scale=1000.0)  # read as mm: a 0.2 mm sand grain
    assert grain_size(g) == pytest.approx(0.2, rel=0.02)
    # "voxel" lengths have no physical size to check
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_grains(tmp_path, units="voxel")


def test_scale_multiplies_voxel_size_of_labels(tmp_path):
    np.save(tmp_path / "labels.npy", _labels())
    plain = load_grains(tmp_path / "labels.npy", voxel_size=0.5, units="mm", min_voxels=50)
    scaled = load_grains(tmp_path / "labels.npy", voxel_size=0.5, units="um", scale=1000.0, min_voxels=50)
    np.testing.assert_allclose(scaled[0].points, plain[0].points * 1000.0)


def test_labels_mixups_warn(tmp_path):
    mask = np.zeros((24, 24, 24), bool)
    mask[4:20, 4:20, 4:20] = True
    np.save(tmp_path / "mask.npy", mask)
    with pytest.warns(UserWarning, match=r"mask.npy: .* looks like a binary mask .* data.source=volume"):
        load_grains(tmp_path / "mask.npy", units="um", voxel_size=10.0)
    np.save(tmp_path / "floats.npy", _labels().astype(np.float32))
    with pytest.warns(UserWarning, match=r"floats.npy: the labelled volume is stored as float32"):
        grains = load_grains(tmp_path / "floats.npy", units="um", voxel_size=10.0, min_voxels=50)
    assert len(grains) == 2
    # a greyscale scan with the outside of its field of view set to 0, given as labels
    rng = np.random.default_rng(0)
    grey = rng.normal(20000, 2000, (40, 40, 40)).clip(1, 65535).astype(np.uint16)
    grey[:, :4] = 0
    np.save(tmp_path / "grey.npy", grey)
    with pytest.warns(UserWarning, match=r"grey.npy: the labelled volume looks like a greyscale scan.*distinct labels"
                                         r".*% of neighbouring solid voxels share a label.*data.source=volume"):
        with pytest.raises(ValueError, match="grey.npy: no label has at least 100 voxels"):
            load_grains(tmp_path / "grey.npy", units="um", voxel_size=10.0)


def test_labels_without_solid_or_background_fail(tmp_path):
    np.save(tmp_path / "empty.npy", np.zeros((10, 10, 10), np.uint8))
    with pytest.raises(ValueError, match="empty.npy: labelled volume has no grains"):
        load_grains(tmp_path / "empty.npy")
    np.save(tmp_path / "full.npy", np.full((10, 10, 10), 7, np.uint16))
    with pytest.raises(ValueError, match="full.npy: labelled volume has no background .*all solid"):
        load_grains(tmp_path / "full.npy")


@pytest.mark.parametrize("values, words", [
    (np.full((5, 3), "1.0"), "holds text"),
    (np.ones((5, 3), np.complex64), "holds complex numbers"),
])
def test_odd_dtype_cloud_names_the_file(tmp_path, values, words):
    np.save(tmp_path / "odd.npy", values)
    with pytest.raises(ValueError, match=f"odd.npy: {words}"):
        load_grains(tmp_path / "odd.npy")


def test_segment_stage_writes_skipped_and_scale(tmp_path, make_cfg):
    from mbgen.pipeline import run_stage

    (tmp_path / "meshes").mkdir()
    folder = _folder_with_a_bad_mesh(tmp_path / "meshes")
    run = tmp_path / "run"
    cfg = make_cfg("data.source=meshes", f"data.path={folder}", "data.units=mm", "data.on_error=skip",
                   "data.scale=2.0", "data.max_points=200")
    with pytest.warns(UserWarning, match="3.stl: skipped"):
        metrics = run_stage(cfg, run, "segment")
    assert metrics["grains"] == 2 and metrics["skipped"] == 1
    import pandas as pd

    table = pd.read_csv(run / "segment" / "skipped.csv")
    assert list(table.columns) == ["file", "reason"] and table.file.tolist() == [str(folder / "3.stl")]
    gs = GrainSet.load(run / "segment" / "grains.npz")
    assert gs.meta["scale"] == 2.0 and len(gs.meta["skipped"]) == 1
    assert grain_size(gs.grains[0]) == pytest.approx(2 * 2 * 1.1, rel=0.03)
