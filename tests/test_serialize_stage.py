import numpy as np
import pytest
import trimesh

from mbgen.config import AppConfig
from mbgen.io.grains import Grain, GrainSet
from mbgen.metaball import AvatarSet
from mbgen.pipeline import StageContext, run_stage, stage_done, write_manifest
from mbgen.serialize.fit import serializer_config


def test_stage_writes_avatars_report_and_resumes(tmp_path, monkeypatch):
    grains = []
    for i, a in enumerate([(1.0, 0.8, 0.6), (1.2, 1.0, 0.7), (0.9, 0.9, 0.9)]):
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(a)
        grains.append(Grain(name=f"g{i}", points=np.asarray(mesh.vertices), normals=np.asarray(mesh.vertex_normals),
                              mesh=mesh, units="mm"))
    (tmp_path / "segment").mkdir()
    GrainSet(grains=grains, source="test", units="mm").save(tmp_path / "segment" / "grains.npz")
    write_manifest(tmp_path, "segment")
    s = serializer_config("default", {"n": 6, "m": 150, "batch": 2, "ga": {"population": 8, "generations": 4},
                                           "gs": {"steps": 60}, "metrics": {"resolution": 24, "iou_grid": 32}})
    cfg = AppConfig(serializer=s, progress=False)
    out = run_stage(cfg, tmp_path, "serialize")
    av = AvatarSet.load(tmp_path / "serialize" / "avatars.npz")
    assert av.names == ["g0", "g1", "g2"] and av.n == 6
    assert set(av.metrics) >= {"iou", "rms", "dist_mean"}
    assert out["median_iou"] > 0.7
    assert (tmp_path / "serialize" / "fit_report.csv").read_text().startswith("name,rms,iou")
    # a rerun finds every part and fits nothing: same avatars, no new work
    parts = sorted((tmp_path / "serialize" / "parts").glob("*.npz"))
    assert len(parts) == 3
    import mbgen.stages.serialize as st

    real_fit = st.fit_batches

    def no_refit(batches, *a, **k):
        for _ in batches:
            pytest.fail("finished grains were refitted")
        yield from ()

    monkeypatch.setattr(st, "fit_batches", no_refit)
    monkeypatch.setattr(st, "fit_grains", lambda *a, **k: pytest.fail("finished grains were refitted"))
    run_stage(cfg, tmp_path, "serialize")
    np.testing.assert_array_equal(AvatarSet.load(tmp_path / "serialize" / "avatars.npz").k, av.k)
    # other settings: the old parts do not pass for results of the new ones
    monkeypatch.setattr(st, "fit_batches", real_fit)
    import mbgen.serialize.fit as fit

    refitted, real_batch = [], fit._fit_batch
    monkeypatch.setattr(fit, "_fit_batch", lambda b, *a, **k: refitted.extend(x.name for x in b) or real_batch(b, *a, **k))
    cfg.serializer.gs.steps = 30
    run_stage(cfg, tmp_path, "serialize")
    # the last batch (g2 alone) is padded inside fit_hulls, not with a second grain g2
    assert sorted(refitted) == ["g0", "g1", "g2"]
    # a shard does part of the stage: it writes no manifest, and the one before no longer holds
    # (the shard refitted its grains); the plain run after it merges
    cfg.serializer.gs.steps = 20
    cfg.serializer.num_shards, cfg.serializer.shard = 2, 0
    run_stage(cfg, tmp_path, "serialize")
    assert not stage_done(tmp_path, "serialize")
    refitted.clear()
    cfg.serializer.num_shards, cfg.serializer.shard = 1, 0
    run_stage(cfg, tmp_path, "serialize")
    assert refitted == ["g1"] and stage_done(tmp_path, "serialize")


def test_bad_shard_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="serializer.shard must satisfy 0 <= shard < num_shards"):
        serializer_config("default", {"shard": 2, "num_shards": 2})
    cfg = AppConfig(progress=False)
    cfg.serializer.shard, cfg.serializer.num_shards = 2, 2  # set after the config was checked
    from mbgen.stages.serialize import run

    with pytest.raises(ValueError, match="shard"):
        run(cfg, StageContext(run_dir=tmp_path, stage="serialize"))
