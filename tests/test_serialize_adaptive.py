"""serializer.n: any whole number, or "auto" (the fewest control points within a tolerance), and
avatar sets of mixed n."""

import numpy as np
import pytest
import trimesh

from mbgen.config import ConfigError, compose, validate
from mbgen.io.grains import Grain
from mbgen.metaball import AvatarSet, Metaball
from mbgen.serialize.fit import fit_error, fit_grains, fit_metaball, pad_result, serializer_config

# small and fast: every n tried compiles the fit once, so the test tries few (2, 4, 8)
SMALL = dict(m=250, ga={"population": 8, "generations": 4}, gs={"steps": 80, "rounds": 2},
             occupancy={"enabled": False}, metrics={"resolution": 32, "iou_grid": 32})


def _grain(name, mesh):
    pts, faces = trimesh.sample.sample_surface_even(mesh, 3000, seed=0)
    return Grain(name=name, points=pts, normals=mesh.face_normals[faces], mesh=mesh, units="mm")


@pytest.mark.parametrize("overrides, key", [
    (["serializer.n=0"], "serializer.n"),
    (["serializer.n=many"], "serializer.n"),
    (["serializer.n=auto", "serializer.tolerance=0"], "serializer.tolerance"),
    (["serializer.n=auto", "serializer.n_min=40", "serializer.n_max=20"], "serializer.n_max"),
])
def test_bad_n_settings_are_config_errors_naming_the_key(overrides, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        validate(compose(overrides))


def test_auto_and_any_whole_n_compose_and_the_model_sees_the_padded_n():
    app = validate(compose(["serializer.n=auto", "serializer.n_max=80"]))
    assert app.serializer.n == "auto" and app.model.n_control == 80
    app = validate(compose(["serializer.n=7"]))
    assert app.serializer.n == 7 and app.model.n_control == 7


def test_fit_error_is_the_worse_of_sphericity_and_area_or_the_cloud_distance():
    assert fit_error({"err_phi": 0.01, "area_err": -0.03, "cloud_dist_p95": 0.5}) == pytest.approx(0.03)
    assert fit_error({"err_phi": np.nan, "area_err": np.nan, "cloud_dist_p95": 0.004}) == pytest.approx(0.004)
    assert fit_error({"err_phi": np.nan, "area_err": np.nan, "cloud_dist_p95": np.nan}) == np.inf


def test_padding_changes_no_solid_and_mixed_n_sets_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    a = AvatarSet(k=rng.uniform(0.1, 0.3, (2, 5)), centers=rng.normal(0, 0.3, (2, 5, 3)), names=["a0", "a1"],
                  metrics={"n": np.array([5.0, 5.0])})
    b = AvatarSet(k=rng.uniform(0.1, 0.3, (1, 9)), centers=rng.normal(0, 0.3, (1, 9, 3)), names=["b0"],
                  metrics={"n": np.array([9.0])})
    both = AvatarSet.concatenate([a, b])
    assert both.n == 9 and both.names == ["a0", "a1", "b0"]
    pts = rng.normal(0, 1.0, (200, 3))
    np.testing.assert_allclose(both[0].field(pts), a[0].field(pts), rtol=1e-6)  # float32 field, summed in another order
    back = AvatarSet.load(both.save(tmp_path / "mixed.npz"))
    np.testing.assert_array_equal(back.k, both.k)
    np.testing.assert_array_equal(back.metrics["n"], [5, 5, 9])
    assert np.count_nonzero(back.k[0]) == 5
    with pytest.raises(ValueError, match="cannot pad 9 control points down to 5"):
        b.padded(5)
    r = pad_result({"k": np.ones(3), "centers": np.ones((3, 3)), "name": "x"}, 6)
    assert r["k"].tolist() == [1, 1, 1, 0, 0, 0] and r["centers"].shape == (6, 3)


def test_fit_metaball_refuses_auto_with_a_pointer_to_the_stage():
    with pytest.raises(ValueError, match="n='auto' is for fit_grains"):
        fit_metaball(np.random.default_rng(0).normal(size=(100, 3)), n="auto")


@pytest.mark.slow  # three compiled fits (n = 2, 4, 8): about a minute alone on 2 cores
def test_auto_stops_at_its_tolerance_and_a_cube_needs_more_points_than_a_sphere():
    sphere = _grain("sphere", trimesh.creation.icosphere(subdivisions=3, radius=1.0))
    cube = _grain("cube", trimesh.creation.box(extents=(2.0, 2.0, 2.0)))
    # measured with these settings: the cube's sphericity error is +24 % at n = 2 and 4, +9 % at 8
    tol = 0.1
    cfg = serializer_config("default", {"n": "auto", "n_min": 2, "n_max": 16, "tolerance": tol, **SMALL})
    res = {r["name"]: r for r in fit_grains([sphere, cube], cfg, seed=0)}
    for name, r in res.items():
        met = r["metrics"]
        assert len(r["k"]) == 16  # padded to the cap
        assert np.count_nonzero(r["k"]) <= met["n"]
        assert met["fit_error"] == pytest.approx(max(abs(met["err_phi"]), abs(met["area_err"])))
        assert met["n"] < 16 and met["fit_error"] <= tol  # both stopped at the tolerance, before the cap
    assert res["sphere"]["metrics"]["n"] == 2
    assert res["cube"]["metrics"]["n"] > 2
