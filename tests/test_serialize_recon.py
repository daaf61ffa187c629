"""Reconstruction of a scanned cloud for grains with no true solid (issue #18 item 4), known answers.

The reconstruction needs the optional pymeshlab (`pip install mbgen[recon]`): the tests that run it
skip without it; those of the report's behaviour without it always run.
"""

import sys

import numpy as np
import pytest
import trimesh

from mbgen import Metaball
from mbgen.features import shape_features
from mbgen.serialize.metrics import RECON_METRICS, fit_metrics
from mbgen.serialize.recon import ReconstructionUnavailable, radial_normals, reconstruct_cloud


def _sphere_cloud(m=6000, r=1.0, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(m, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    # normals of either sign, as scanners export them
    return r * p + np.array([3.0, -1.0, 2.0]), p * rng.choice([-1.0, 1.0], size=(m, 1))


def _pymeshlab():
    try:
        import pymeshlab  # noqa: F401
    except (ImportError, OSError) as e:
        pytest.skip(f"pymeshlab not installed or does not load ({e}); pip install 'mbgen[recon]'")


def test_radial_normals_turn_every_normal_outward():
    p, n = _sphere_cloud(500)
    out = radial_normals(p, n)
    assert np.allclose(out, p - np.array([3.0, -1.0, 2.0]), atol=1e-9)
    est = radial_normals(p, None)  # estimated from the neighbours, then turned outward
    u = (p - p.mean(axis=0)) / np.linalg.norm(p - p.mean(axis=0), axis=1, keepdims=True)
    assert np.mean(np.sum(est * u, axis=1) > 0.9) > 0.99


def test_without_pymeshlab_the_report_columns_are_nan(monkeypatch):
    monkeypatch.setitem(sys.modules, "pymeshlab", None)  # import pymeshlab -> ImportError
    p, n = _sphere_cloud(500)
    with pytest.raises(ReconstructionUnavailable, match="mbgen\\[recon\\]"):
        reconstruct_cloud(p, n)
    ball = Metaball(k=np.array([1.0]), centers=np.array([[3.0, -1.0, 2.0]]))
    met = fit_metrics(ball, p, normals=n, cloud=p, cloud_normals=n, reconstruct=True)
    assert all(np.isnan(met[k]) for k in RECON_METRICS)
    assert np.isfinite(met["cloud_dist_mean"])


def test_reconstruct_rejects_too_few_points():
    _pymeshlab()
    with pytest.raises(ValueError, match="stone7: reconstruction needs at least 10 points"):
        reconstruct_cloud(np.zeros((3, 3)), name="stone7")


def test_sphere_cloud_reconstructs_to_a_sphere():
    _pymeshlab()
    p, n = _sphere_cloud()
    rec = reconstruct_cloud(p, n)
    assert rec.is_watertight and rec.volume > 0
    f = shape_features(rec)
    assert f["phi"] == pytest.approx(1.0, abs=0.01)
    assert f["V"] == pytest.approx(4 / 3 * np.pi, rel=0.02)
    assert f["A"] == pytest.approx(4 * np.pi, rel=0.02)


def _cube_cloud(drop):
    """A 2-unit cube's surface sampled without the points where `drop(points)` is true (a patch the
    scanner did not see), normals of either sign."""
    rng = np.random.default_rng(1)
    cube = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    p, fi = trimesh.sample.sample_surface(cube, 12000, seed=1)
    keep = ~drop(p)
    return cube, p[keep], cube.face_normals[fi][keep] * rng.choice([-1.0, 1.0], size=(int(keep.sum()), 1))


@pytest.mark.slow
def test_a_small_hole_is_bridged_and_reported_and_the_avatar_is_seen_too_round():
    _pymeshlab()
    # a disc of radius 0.4 missing from the bottom face: 2 % of the area, bridged by the reconstruction
    cube, p, n = _cube_cloud(lambda q: (q[:, 2] < -0.999) & (np.hypot(q[:, 0], q[:, 1]) < 0.4))
    rec = reconstruct_cloud(p, n, name="holed cube")
    assert rec.is_watertight
    f = shape_features(rec)
    assert f["V"] == pytest.approx(8.0, rel=0.02) and f["A"] == pytest.approx(24.0, rel=0.03)
    # a ball of the cube's volume is measured as too spherical, by the ball/cube ratio of sphericities
    r = (8.0 * 3 / (4 * np.pi)) ** (1 / 3)
    ball = Metaball(k=np.array([r * r]), centers=np.zeros((1, 3)))
    met = fit_metrics(ball, p, normals=n, cloud=p, cloud_normals=n, reconstruct=True, name="holed cube")
    phi_cube = np.pi ** (1 / 3) * 48 ** (2 / 3) / 24
    assert met["recon_err_phi"] == pytest.approx(1 / phi_cube - 1, abs=0.03)
    assert abs(met["recon_err_V"]) < 0.03
    # the bridged disc is 0.5 of 24 area units; the measure sees it (not the cube's scanned faces)
    assert 0.005 < met["recon_gap"] < 0.03
    # with a true solid the reconstruction is not run: the feature errors say it all
    with_truth = fit_metrics(ball, p, normals=n, mesh=cube, cloud=p, cloud_normals=n, reconstruct=True)
    assert all(np.isnan(with_truth[k]) for k in RECON_METRICS)


@pytest.mark.slow
def test_a_whole_missing_face_gives_no_solid_and_nan_not_a_wrong_number():
    _pymeshlab()
    cube, p, n = _cube_cloud(lambda q: q[:, 2] < -0.999)
    with pytest.raises(ValueError, match="open cube: screened Poisson reconstruction gave no closed surface"):
        reconstruct_cloud(p, n, name="open cube")
    ball = Metaball(k=np.array([1.5]), centers=np.zeros((1, 3)))
    met = fit_metrics(ball, p, normals=n, cloud=p, cloud_normals=n, reconstruct=True, name="open cube")
    assert all(np.isnan(met[k]) for k in RECON_METRICS)
