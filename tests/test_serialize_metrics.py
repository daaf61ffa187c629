"""The fit report against true solids and against the scanned cloud, with known answers."""

import numpy as np
import pytest
import trimesh

from mbgen import Metaball
from mbgen.io.grains import outer_shell
from mbgen.serialize.metrics import CLOUD_METRICS, FEATURE_ERRORS, cloud_agreement, feature_errors, fit_metrics


def _ball(r=1.0):
    return Metaball(k=np.array([r * r]), centers=np.zeros((1, 3)))


def test_feature_errors_of_a_sphere_against_spheres():
    avatar = _ball(1.0).mesh(48)
    same = feature_errors(avatar, trimesh.creation.icosphere(5, radius=1.0))
    assert set(same) == set(FEATURE_ERRORS)
    assert max(abs(v) for v in same.values()) < 0.01
    # a sphere twice the size: lengths -1/2, areas -3/4, volumes -7/8, shape ratios unchanged
    big = feature_errors(avatar, trimesh.creation.icosphere(5, radius=2.0))
    for key, want in {"err_A": -0.75, "err_V": -0.875, "err_Dn": -0.5, "err_Ds": -0.5}.items():
        assert big[key] == pytest.approx(want, abs=0.01)
    for key in ("err_phi", "err_CSF", "err_Dns", "err_C"):
        assert abs(big[key]) < 0.01


def test_feature_errors_see_angularity():
    # a ball fitted to a cube: right volume, too little area and too much sphericity
    cube = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    r = (8.0 * 3 / (4 * np.pi)) ** (1 / 3)
    err = feature_errors(_ball(r).mesh(64), cube)
    assert abs(err["err_V"]) < 0.01
    sphere_area, cube_area = 4 * np.pi * r * r, 24.0
    assert err["err_A"] == pytest.approx(sphere_area / cube_area - 1, abs=0.01)
    assert err["err_phi"] == pytest.approx(1.0 / (np.pi ** (1 / 3) * 48 ** (2 / 3) / 24) - 1, abs=0.01)


def test_cloud_agreement_on_the_avatars_own_surface():
    ball = _ball(1.0)
    pts = trimesh.creation.icosphere(3, radius=1.0).vertices
    surface = trimesh.sample.sample_surface(ball.mesh(64), 20000, seed=0)[0]
    good = cloud_agreement(ball, pts, pts, surface=surface, d_eq=2.0)
    assert good["cloud_dist_mean"] < 0.01 and good["normal_cos"] == pytest.approx(1.0, abs=1e-6)
    # scanners export normals of either sign: a flipped normal agrees as well
    flipped = cloud_agreement(ball, pts, np.where(pts[:, :1] > 0, pts, -pts), surface=surface, d_eq=2.0)
    assert flipped["normal_cos"] == pytest.approx(1.0, abs=1e-6)
    # normals tilted by 60 degrees agree by cos 60 = 0.5
    t = np.cross(pts, np.array([0.3, 0.5, 0.8]))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    tilted = cloud_agreement(ball, pts, 0.5 * pts + np.sqrt(0.75) * t, surface=surface, d_eq=2.0)
    assert tilted["normal_cos"] == pytest.approx(0.5, abs=1e-6)
    off = cloud_agreement(ball, 1.2 * pts, None, surface=surface, d_eq=2.0)
    assert off["cloud_dist_mean"] == pytest.approx(0.1, abs=0.01) and np.isnan(off["normal_cos"])


def test_fit_metrics_reports_every_feature_error_and_nan_without_truth():
    ball = _ball(1.0)
    pts = trimesh.creation.icosphere(3, radius=1.0).vertices
    with_truth = fit_metrics(ball, pts, normals=pts, mesh=trimesh.creation.icosphere(5, radius=1.0), iou_grid=32)
    assert all(abs(with_truth[k]) < 0.01 for k in FEATURE_ERRORS) and with_truth["iou"] > 0.95
    cloud_only = fit_metrics(ball, pts, normals=pts)
    assert all(np.isnan(cloud_only[k]) for k in FEATURE_ERRORS)
    assert all(np.isfinite(cloud_only[k]) for k in CLOUD_METRICS)


def test_outer_shell_drops_cavities_and_rewinds():
    outer = trimesh.creation.icosphere(3, radius=1.0)
    cavity = trimesh.creation.icosphere(2, radius=0.4)
    cavity.invert()
    solid, note = outer_shell(trimesh.util.concatenate([outer, cavity]))
    assert solid.volume == pytest.approx(outer.volume) and "1 inner shell" in note
    inside_out = outer.copy()
    inside_out.invert()
    solid, note = outer_shell(inside_out)
    assert solid.volume > 0 and "re-wound" in note
    assert outer_shell(outer)[1] == ""
    far = trimesh.creation.icosphere(2, radius=0.4)
    far.apply_translation((5, 0, 0))
    with pytest.raises(ValueError, match="two.stl: holds 2 separate solids"):
        outer_shell(trimesh.util.concatenate([outer, far]), where="two.stl")


def test_truth_notes_round_trip(tmp_path):
    from mbgen.io.grains import Grain, GrainSet

    m = trimesh.creation.icosphere(2)
    g = Grain(name="a", points=m.vertices, mesh=m, truth_note="re-wound outward")
    back = GrainSet.load(GrainSet(grains=[g, Grain(name="b", points=m.vertices)]).save(tmp_path / "g.npz"))
    assert [x.truth_note for x in back.grains] == ["re-wound outward", ""]


def test_fit_summary_lists_medians_and_what_was_done_to_the_truth():
    from mbgen.serialize.metrics import fit_summary_markdown

    nan = np.nan
    cols = {key: np.array([nan, nan, nan]) for key in (*FEATURE_ERRORS, *CLOUD_METRICS)}
    cols.update(rms=np.array([0.1, 0.1, 0.1]), iou=np.array([0.9, 0.95, nan]),
                err_phi=np.array([0.02, 0.06, nan]), cloud_dist_mean=np.array([0.01, 0.02, 0.03]))
    md = fit_summary_markdown(cols, {"a": "re-wound outward", "b": ""})
    assert "2 of 3 grains have a true solid" in md and "median 0.925" in md
    assert "+4.0 % | 4.0 % | +6.0 %" in md and "2.00 % of the equivalent diameter" in md
    assert "a: re-wound outward" in md and "b:" not in md


def test_poor_fits_names_each_grain_and_why():
    from mbgen.serialize.metrics import fit_summary_markdown, poor_fits

    nan = np.nan
    cols = {key: np.array([nan, nan, nan]) for key in (*FEATURE_ERRORS, *CLOUD_METRICS)}
    cols.update(rms=np.array([0.1, 0.2, 0.1]), iou=np.array([0.95, 0.87, nan]),
                cloud_dist_p95=np.array([0.02, 0.03, 0.086]), cloud_dist_mean=np.array([0.01, 0.01, 0.03]))
    poor = poor_fits(["a", "b", "1"], cols, cloud_p95=0.05, iou=0.9)
    assert poor == {"b": "IoU 0.870 < 0.9", "1": "cloud p95 distance 8.6 % of D_eq > 5 %"}
    md = fit_summary_markdown(cols, None, poor)
    assert "Poorest fits (2 of 3 grains" in md and "1: cloud p95 distance 8.6 %" in md
    assert poor_fits(["a", "b", "1"], cols, cloud_p95=0.1, iou=0.8) == {}
