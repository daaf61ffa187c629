import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from mbgen.serialize.fit import _stack, fit_hulls, fit_metaball, serializer_config
from mbgen.serialize.gradient import switch_off_stray_points
from mbgen.serialize.hull import prepare_hull

# one small, fast configuration for every test here (compiles once)
SMALL = dict(m=300, ga={"population": 8, "generations": 10}, gs={"steps": 150}, metrics={"resolution": 32, "iou_grid": 40})


def _ellipsoid(a=(2.0, 1.2, 0.8), subdiv=3):
    mesh = trimesh.creation.icosphere(subdivisions=subdiv, radius=1.0)
    mesh.apply_scale(a)
    mesh.apply_translation([5.0, -3.0, 1.0])
    return mesh


def test_small_fit_quality_on_an_ellipsoid():
    mesh = _ellipsoid()
    res = fit_metaball(mesh.vertices, n=12, seed=0, normals=mesh.vertex_normals, mesh=mesh, **SMALL)
    # the avatar is in the input frame (not centred) and covers the true solid
    assert np.allclose(np.asarray(res.metaball.centers).mean(axis=0), [5.0, -3.0, 1.0], atol=0.5)
    assert res.metrics["iou"] > 0.9
    assert res.metrics["rms"] < 0.1
    assert abs(res.metrics["vol_err"]) < 0.1


def test_gradient_search_improves_on_the_ga():
    mesh = _ellipsoid()
    cfg = serializer_config("default", {"n": 12, **SMALL, "init": "random", "calibrate": False})
    h = prepare_hull(mesh.vertices, m=300, rng=0)
    r = fit_hulls([h], cfg, seed=0)[0]
    assert r["history_ga"][-1] <= r["history_ga"][0]  # elitist: never worse
    assert r["F_gs"] < r["F_ga"]


def test_anomaly_cleaning_removes_negative_k_and_outside_points():
    h = prepare_hull(_ellipsoid().vertices, m=200, rng=0)
    _, _, eq, _, _ = _stack([h])
    k = jnp.array([[0.1, -0.05, 0.2, 0.3]])
    c = jnp.array([[[0.0, 0, 0], [0.1, 0, 0], [50.0, 0, 0], [0, 0.1, 0]]])
    out = np.asarray(switch_off_stray_points(k, c, eq))
    np.testing.assert_allclose(out, [[0.1, 0.0, 0.0, 0.3]])


def test_nlopt_global_runs_and_unknown_algorithm_is_an_error():
    mesh = _ellipsoid(subdiv=2)
    res = fit_metaball(mesh.vertices, n=6, config="nlopt", metrics=False, m=150,
                       optimizer={"algorithm": "GN_ESCH", "maxeval": 200}, gs={"steps": 50})
    assert np.isfinite(res.metrics["F_gs"])
    with pytest.raises(ValueError, match="unknown NLopt algorithm 'GN_NOPE'"):
        fit_metaball(mesh.vertices, n=6, config="nlopt", metrics=False, m=150, optimizer={"algorithm": "GN_NOPE"})


def test_bad_config_and_input_are_clear_errors():
    mesh = _ellipsoid(subdiv=2)
    with pytest.raises(ValueError, match="unknown serializer config"):
        fit_metaball(mesh.vertices, config="nope")
    with pytest.raises(ValueError, match="bad override"):
        fit_metaball(mesh.vertices, ga={"popsize": 3})
    with pytest.raises(ValueError, match="NaN"):
        fit_metaball(np.full((100, 3), np.nan))


import os

DATA = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data")) / "stones-eesd20"


@pytest.mark.skipif(not (DATA / "meshes" / "9.stl").exists(), reason="../shared/data/stones-eesd20 absent")
def test_real_stone_quality_small():
    from mbgen.io.grains import load_grains

    (g,) = load_grains(DATA / "9.ply", truth_meshes=DATA / "meshes")
    res = fit_metaball(g.points, n=40, seed=0, normals=g.normals, mesh=g.mesh, m=1000, metrics={"resolution": 40, "iou_grid": 48})
    assert res.metrics["iou"] > 0.85


def test_a_grain_fits_the_same_wherever_it_sits_in_the_batch():
    # the pipeline fits the stones in batches of 8 of 20, the experiments in other batches: a grain's
    # random stream comes from (seed, name), so its fit must not depend on its neighbours
    from mbgen.io.grains import Grain
    from mbgen.serialize.fit import fit_grains

    cfg = serializer_config("default", {"n": 6, "m": 150, "ga": {"population": 8, "generations": 4},
                                             "gs": {"steps": 20}, "metrics": {"resolution": 16, "iou_grid": 20}})
    a, b = _ellipsoid(subdiv=2), _ellipsoid((1.5, 1.0, 0.7), subdiv=2)
    ga = Grain("a", a.vertices, a.vertex_normals, a)
    gb = Grain("b", b.vertices, b.vertex_normals, b)
    first = fit_grains([ga, gb], cfg, seed=3)[0]
    second = fit_grains([gb, ga], cfg, seed=3)[1]  # same shapes, one compile; batch positions swapped
    np.testing.assert_allclose(second["k"], first["k"], rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(second["centers"], first["centers"], rtol=1e-4, atol=1e-6)
    assert second["metrics"]["evals"] == 8 * (1 + 2 * 4)


def test_overlapped_host_work_gives_the_same_fits_and_reports():
    # fit_hulls labels the polish's points on a second thread and fit_batches makes a batch's fit
    # report while the next batch is fitted: the same numbers as doing each in turn
    from mbgen.io.grains import Grain
    from mbgen.serialize.fit import fit_batches, fit_grains

    cfg = serializer_config("default", {"n": 6, "m": 150, "ga": {"population": 8, "generations": 4},
                                        "gs": {"steps": 20}, "occupancy": {"steps": 20, "samples": 2000, "batch": 500},
                                        "metrics": {"resolution": 16, "iou_grid": 20, "reconstruct": False}})
    meshes = [_ellipsoid(subdiv=2), _ellipsoid((1.5, 1.0, 0.7), subdiv=2), _ellipsoid((1.1, 1.0, 0.9), subdiv=2)]
    # the last grain a bare cloud: its report takes the cloud-distance path on the report thread
    grains = [Grain(f"g{i}", m.vertices, m.vertex_normals, m if i < 2 else None) for i, m in enumerate(meshes)]
    hulls = [prepare_hull(m.vertices, m=150, normals=m.vertex_normals, rng=0) for m in meshes[:2]]
    beside, in_turn = (fit_hulls(hulls, cfg, seed=1, overlap=o) for o in (True, False))
    for x, y in zip(beside, in_turn):
        np.testing.assert_array_equal(x["k"], y["k"])
        np.testing.assert_array_equal(x["centers"], y["centers"])
    batches = [grains[:2], grains[2:]]
    piped = list(fit_batches(batches, cfg, seed=1, pad_to=2))
    plain = [fit_grains(b, cfg, seed=1, pad_to=2) for b in batches]
    assert [[r["name"] for r in b] for b in piped] == [["g0", "g1"], ["g2"]]
    for x, y in zip(sum(piped, []), sum(plain, [])):
        for key in ("k", "centers", "translation", "scale"):
            np.testing.assert_array_equal(x[key], y[key])
        assert {m: v for m, v in x["metrics"].items() if m != "seconds"} == pytest.approx(
            {m: v for m, v in y["metrics"].items() if m != "seconds"}, rel=0, abs=0, nan_ok=True)


def test_a_failing_fit_report_fails_the_batch_run(monkeypatch):
    # the report runs on another thread: its error must still reach the caller, not vanish
    import mbgen.serialize.fit as fit
    from mbgen.io.grains import Grain

    cfg = serializer_config("default", {"n": 6, "m": 150, "ga": {"population": 8, "generations": 2},
                                        "gs": {"steps": 5}, "occupancy": {"enabled": False},
                                        "metrics": {"resolution": 16, "iou_grid": 20, "reconstruct": False}})
    m = _ellipsoid(subdiv=2)
    batches = [[Grain(name, m.vertices, m.vertex_normals, m)] for name in ("first", "second")]
    real = fit.fit_metrics

    def broken(*a, name=None, **k):
        if name == "first":
            raise RuntimeError("report of 'first' failed")
        return real(*a, name=name, **k)

    monkeypatch.setattr(fit, "fit_metrics", broken)
    # the first batch's report fails on its thread while the second batch is fitted
    with pytest.raises(RuntimeError, match="report of 'first' failed"):
        list(fit.fit_batches(batches, cfg, seed=0))


def test_occupancy_labels_are_correct_on_a_sphere():
    from mbgen.serialize.occupancy import occupancy_labels

    mesh = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    h = prepare_hull(mesh.vertices, m=1500, normals=mesh.vertex_normals, rng=0)
    for hull in (h, dataclasses.replace(h, normals=-h.normals), dataclasses.replace(h, normals=None)):
        # given outward normals, inward ones (flipped back by majority) and estimated ones
        q, y = occupancy_labels(hull, samples=4000, band=0.2, far_fraction=0.2, neighbours=8, rng=0)
        r = np.linalg.norm(q, axis=1)  # unit sphere: RMS radius 1, so the fitting frame is the input
        clear = np.abs(r - 1.0) > 0.02  # off the polygonal surface's chord error
        assert np.all((y[clear] > 0) == (r[clear] < 1.0))
        assert 0.3 < np.mean(y > 0) < 0.7


def test_occupancy_gradient_written_out_matches_autodiff():
    import jax

    from mbgen.serialize.kernel import field_at
    from mbgen.serialize.occupancy import occupancy_loss_and_grad

    rng = np.random.default_rng(0)
    k = jnp.asarray(rng.uniform(0.01, 0.05, (2, 7)), jnp.float32)
    c = jnp.asarray(rng.normal(size=(2, 7, 3)) * 0.3, jnp.float32)
    q = jnp.asarray(rng.normal(size=(2, 500, 3)), jnp.float32)
    y = jnp.asarray(np.where(rng.random((2, 500)) < 0.5, 1.0, -1.0), jnp.float32)
    T = 0.1

    def total(params):
        s = jnp.log(jnp.maximum(field_at(params[0], params[1], q), 1e-30))
        per = T * jnp.mean(jax.nn.softplus(-y * s / T), axis=-1)
        return jnp.sum(per), per

    (_, per_ad), (gk_ad, gc_ad) = jax.value_and_grad(total, has_aux=True)((k, c))
    per, (gk, gc) = occupancy_loss_and_grad(k, c, q, y, T)
    np.testing.assert_allclose(per, per_ad, rtol=1e-5)
    np.testing.assert_allclose(gk, gk_ad, rtol=1e-4, atol=1e-6 * float(jnp.max(jnp.abs(gk_ad))))
    np.testing.assert_allclose(gc, gc_ad, rtol=1e-4, atol=1e-6 * float(jnp.max(jnp.abs(gc_ad))))


def test_occupancy_polish_raises_the_iou_over_the_gradient_search():
    # an edged grain: the surface loss rounds the edges and corners of a box off
    mesh = trimesh.creation.box(extents=(2.0, 1.4, 0.8))
    pts, fi = trimesh.sample.sample_surface_even(mesh, 3000, seed=0)
    nrm = mesh.face_normals[fi]
    kw = dict(n=20, seed=0, normals=nrm, mesh=mesh, **SMALL)  # measured: IoU 0.861 -> 0.875
    off = fit_metaball(pts, occupancy={"enabled": False}, **kw)
    on = fit_metaball(pts, occupancy={"enabled": True, "samples": 8000, "batch": 2000}, **kw)
    assert on.metrics["iou"] > off.metrics["iou"] + 0.01


def test_box_iou_of_two_concentric_balls():
    from mbgen.serialize.occupancy import box_iou

    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.uniform(-1.0, 1.0, (1, 200_000, 3)), jnp.float32)
    y = jnp.where(jnp.linalg.norm(q, axis=-1) < 0.8, 1.0, -1.0)
    # one control point: {f >= 1} is the ball of radius sqrt(k) = 0.6; IoU (0.6 / 0.8)^3
    iou = float(box_iou(jnp.array([[0.36]]), jnp.zeros((1, 1, 3)), q, y)[0])
    assert abs(iou - 0.75**3) < 0.01


def test_occupancy_polish_is_kept_only_where_it_raises_the_estimated_iou(monkeypatch):
    import mbgen.serialize.fit as F

    mesh = _ellipsoid(subdiv=2)
    kw = dict(n=8, seed=0, normals=mesh.vertex_normals, metrics=False, m=200, ga={"population": 8, "generations": 4},
              gs={"steps": 50}, occupancy={"samples": 4000, "batch": 1000, "steps": 20})
    off = fit_metaball(mesh.vertices, **{**kw, "occupancy": {"enabled": False}})
    real = F.occupancy_polish
    # a polish that bloats the solid (k x 4: every radius doubled) must be thrown away
    monkeypatch.setattr(F, "occupancy_polish", lambda k, c, *a: (lambda r: (r[0] * 4.0, r[1], r[2]))(real(k, c, *a)))
    bloated = fit_metaball(mesh.vertices, **kw)
    np.testing.assert_allclose(bloated.metaball.k, off.metaball.k, rtol=1e-6)
    np.testing.assert_allclose(bloated.metaball.centers, off.metaball.centers, rtol=1e-6)


def test_bad_occupancy_config_is_a_clear_error():
    mesh = _ellipsoid(subdiv=2)
    for bad, msg in [({"temperature": 0.0}, "occupancy.temperature must be > 0"),
                     ({"batch": 50, "samples": 10}, r"occupancy.batch must be between 1 and samples \(10\)"),
                     ({"far_fraction": 1.5}, r"occupancy.far_fraction must be in \[0, 1\]"),
                     ({"steps": -1}, "occupancy.steps must be >= 0")]:
        with pytest.raises(ValueError, match=msg):
            fit_metaball(mesh.vertices, n=6, metrics=False, m=150, occupancy=bad)


def test_a_registered_global_optimizer_is_selectable_by_name(monkeypatch):
    import dataclasses

    from mbgen.serialize import fit as F

    class FirstOfPopulation(F.GlobalOptimizer):
        """The start population's first member: a global stage that does nothing."""

        def search(self, cfg, start):
            return start.k0[:, 0], start.c0[:, 0], np.zeros((1, len(start.hulls))), [0] * len(start.hulls)

    monkeypatch.setitem(F.GLOBAL_OPTIMIZERS, "first", FirstOfPopulation)
    cfg = serializer_config("default", {"n": 4, "m": 100, "init": "random", "gs": {"rounds": 0},
                                        "occupancy": {"enabled": False}})
    h = prepare_hull(_ellipsoid().vertices, m=100, rng=0)
    r = fit_hulls([h], dataclasses.replace(cfg, optimizer=dataclasses.replace(cfg.optimizer, name="first")))[0]
    assert r["evals"] == 0 and r["k"].shape == (4,)
    with pytest.raises(ValueError, match="serializer.optimizer.name must be one of ga, nlopt, first"):
        fit_hulls([h], dataclasses.replace(cfg, optimizer=dataclasses.replace(cfg.optimizer, name="nope")))


def test_pool_area_estimates_the_area_of_a_sphere_and_of_a_one_ball_avatar():
    # the co-area estimate on the labelled pool: the cloud's area from its tangent-plane distance,
    # and the avatar's from its first-order distance, both ≈ 4π R² on a sphere of radius R
    import jax.numpy as jnp

    from mbgen.serialize.kernel import taubin_distance
    from mbgen.serialize.occupancy import occupancy_labels, pool_area_weights, smooth_delta

    R = 1.0
    x = np.random.default_rng(0).normal(size=(2000, 3))
    x = R * x / np.linalg.norm(x, axis=1, keepdims=True)
    hull = prepare_hull(x, m=len(x), normals=x / R, normalise=False, rng=0)
    q, y, sd = occupancy_labels(hull, samples=32000, band=0.15, far_fraction=0.2, neighbours=8, rng=0,
                                return_distance=True)
    a, area = pool_area_weights(hull, q, sd, band=0.15, far_fraction=0.2, width=0.02)
    assert area == pytest.approx(4 * np.pi * R**2, rel=0.05)
    for r in (R, 0.9 * R):  # a ball of radius r: its own area, 4π r²
        d = taubin_distance(jnp.array([r * r]), jnp.zeros((1, 3)), jnp.asarray(q))
        est = float(np.mean(a * np.asarray(smooth_delta(d, 0.02))))
        assert est == pytest.approx(4 * np.pi * r * r, rel=0.06)


def test_angular_config_composes_and_bad_edge_options_are_named():
    cfg = serializer_config("angular")
    assert cfg.init_edge_fraction == 0.5 and cfg.occupancy.temperature == 0.05 and cfg.init == "interior"
    with pytest.raises(ValueError, match="init_edge_fraction"):
        serializer_config("default", {"init_edge_fraction": 1.5})
    with pytest.raises(ValueError, match="init_edge_depth"):
        serializer_config("default", {"init_edge_depth": 0.0})
