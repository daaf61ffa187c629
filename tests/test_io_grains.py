import numpy as np
import pytest
import tifffile
import trimesh
from scipy.io import savemat

from mbgen import GrainSet, load_grains
from mbgen.io.grains import grains_from_labels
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
