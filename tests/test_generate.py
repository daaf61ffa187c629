import jax
import logging
import numpy as np
import pytest
from vae_helpers import fake_stage, small_cfg, toy_avatars

from mbgen import generate as G
from mbgen.features import shape_features
from mbgen.metaball import AvatarSet
from mbgen.pipeline import StageContext, write_manifest
from mbgen.stages.generate import run as generate_stage
from mbgen.stages.train import run as train_stage
from mbgen.vae import data as D
from mbgen.vae import train as T


def _sphere(n, k0=0.25, at=(0.0, 0.0, 0.0)):
    d = np.zeros((n, 4), np.float32)
    d[0, 0] = k0
    d[:, 1:] = at
    return d


def test_check_solids_counts_empty_and_split_avatars():
    n = 4
    sphere = _sphere(n)
    empty = np.zeros((n, 4), np.float32)
    two = _sphere(n)
    two[1] = [0.25, 3.0, 0.0, 0.0]  # a second sphere of radius 0.5 far away: two pieces
    blob = _sphere(n)
    blob[1] = [0.25, 0.6, 0.0, 0.0]  # overlapping spheres: one piece
    desc = np.stack([sphere, empty, two, blob])
    valid, reasons, _ = G.check_solids(desc, resolution=24, max_pieces=1)
    assert valid.tolist() == [True, False, False, True]
    assert reasons == {"empty": 1, "pieces": 1}
    valid, reasons, _ = G.check_solids(desc, resolution=24, max_pieces=None)
    assert valid.tolist() == [True, False, True, True] and reasons["pieces"] == 0


def test_check_solids_rejects_a_speck_below_the_grid_spacing():
    """A detached piece no grid node lands in is found by its control point; one inside the body is not a piece."""
    n = 4
    speck = _sphere(n)
    speck[1] = [1e-6, 2.0, 0.0, 0.0]  # a sphere of radius ~0.001 beside a ball of radius 0.5
    inner = _sphere(n)
    inner[1] = [1e-6, 0.1, 0.0, 0.0]  # the same weight inside the ball adds nothing
    desc = np.stack([speck, inner])
    for fine in (64, None):
        valid, reasons, _ = G.check_solids(desc, resolution=24, fine=fine, max_pieces=1)
        assert valid.tolist() == [False, True] and reasons["pieces"] == 1
    assert G.check_solids(desc, resolution=24, max_pieces=2)[0].tolist() == [True, True]
    # the old check (nodes only, at the screen's resolution) missed the speck
    values, _, _ = G.solid_grids(desc[:1], resolution=24)
    from scipy import ndimage
    assert ndimage.label(values[0] <= 1.0, structure=np.ones((3, 3, 3)))[1] == 1

def test_check_solids_stray_shortcut_keeps_the_full_fine_checks_decisions():
    """Draws the fine check settles from a stray speck's corner nodes get the decision of the full
    fine grid and its labelling (the check before the shortcut)."""
    from scipy import ndimage

    rng = np.random.default_rng(3)
    # blobs with specks: a fifth of the control points get a tiny weight (as clipped PCA draws do)
    c = rng.normal(0.0, 0.2, (300, 8, 3))
    k = np.where(rng.random((300, 8)) < 0.2, 10 ** rng.uniform(-5, -2.5, (300, 8)), rng.uniform(0.01, 0.05, (300, 8)))
    desc = np.concatenate([k[..., None], c], axis=-1).astype(np.float32)
    res, fine = 16, 32
    valid, reasons, _ = G.check_solids(desc, resolution=res, coarse=12, fine=fine, max_pieces=1)
    # the reference: every avatar the screen does not clear gets its fine grid labelled
    v, o, s = G.solid_grids(desc, resolution=res, coarse=12, exact=False)
    fv, fo, fs = G.solid_grids(desc, resolution=fine, coarse=12, exact=False)
    face, full = ndimage.generate_binary_structure(3, 1), np.ones((3, 3, 3), bool)
    ref, unsure, fine_count = np.zeros(len(desc), bool), np.zeros(len(desc), bool), np.zeros(len(desc), int)
    for i in range(len(desc)):
        if not (v[i] <= 1).any():
            continue
        fine_count[i] = G._count_pieces(fv[i] <= 1, fo[i], fs[i], desc[i, :, 0], desc[i, :, 1:], full)
        unsure[i] = G._count_pieces(v[i] <= 1, o[i], s[i], desc[i, :, 0], desc[i, :, 1:], face) > 1
        ref[i] = fine_count[i] == 1 if unsure[i] else True
    assert np.array_equal(valid, ref) and valid.sum() >= 100
    # the shortcut settles a good part of the unsure draws here, and every draw it calls two pieces
    # is two or more on the fine grid (those the screen clears included)
    fo2, fs2 = G._grid_frames(G._solid_boxes(desc, 12, exact=False), fine)
    two = G._strays_with_a_solid_node(desc, fo2, fs2, fine)
    assert np.array_equal(fo2, fo) and np.array_equal(fs2, fs)
    assert (two & unsure).sum() >= 20 and np.all(fine_count[two] >= 2)
    # so does the shortcut from the field's bounds over the screen's cells (pieces apart)
    apart = G._apart_by_cell_bounds(desc, o, s, res, fo, fs, fine)
    assert (apart & unsure).sum() >= 20 and np.all(fine_count[apart] >= 2)
    assert (apart & ~two).sum() >= 5  # it settles draws the stray shortcut does not


def test_cells_reaching_bounds_the_field_and_cells_apart_follows_26_neighbours():
    from mbgen.grid import cells_apart, cells_reaching

    rng = np.random.default_rng(4)
    k, c = rng.uniform(0.001, 0.01, 6), rng.normal(0.0, 0.3, (6, 3))
    axes = [np.linspace(-1.0, 1.0, 9)] * 3
    level = 0.5
    reach = cells_reaching(k, c, axes, level)
    # a cell that does not reach holds no point with f >= level: sample each cell's points densely
    u = np.linspace(0.0, 1.0, 6)
    for i, j, l in np.argwhere(~reach):
        lo, h = np.array([axes[0][i], axes[1][j], axes[2][l]]), axes[0][1] - axes[0][0]
        pts = lo + h * np.stack(np.meshgrid(u, u, u, indexing="ij"), -1).reshape(-1, 3)
        f = (k / ((pts[:, None] - c[None]) ** 2).sum(-1)).sum(-1)
        assert f.max() < level
    # every cell holding a control point reaches
    cell = np.floor((c - axes[0][0]) / (axes[0][1] - axes[0][0])).astype(int)
    assert reach[cell[:, 0], cell[:, 1], cell[:, 2]].all()
    grid = np.zeros((5, 5, 5), bool)
    grid[0, 0, 0] = grid[1, 1, 1] = grid[3, 3, 3] = True  # a diagonal step joins, a gap does not
    at = lambda *p: np.array(p, np.int64)
    assert not cells_apart(grid, at([0, 0, 0], [1, 1, 1]))
    assert cells_apart(grid, at([0, 0, 0], [3, 3, 3]))
    assert not cells_apart(grid, at([2, 2, 2], [3, 3, 3]))  # the first cell is not in the grid's solid


def test_draw_until_delivers_the_count_and_stops_at_its_cap():
    rng = np.random.default_rng(0)

    def draw(size, round_):
        x = rng.random(size)
        ok = x < 0.25
        return (x[ok], np.full(ok.sum(), round_)), {"low": int((~ok).sum())}

    got = G.draw_until(draw, 100, max_draws=10_000, batch=1000)
    assert len(got.kept[0]) == 100 and got.accepted >= 100 and got.rounds >= 2
    assert got.reasons["low"] == got.drawn - got.accepted
    assert 0.15 < got.acceptance_rate < 0.35 and got.drawn < 1000
    capped = G.draw_until(draw, 100, max_draws=150, batch=1000)
    assert capped.drawn == 150 and len(capped.kept[0]) < 100
    assert f"{capped.accepted} accepted of 150 drawn" in capped.summary()


def test_solid_grid_of_one_point_is_the_distance_over_the_radius():
    desc = _sphere(3, k0=0.49, at=(0.3, -0.2, 0.1))[None]
    values, origin, spacing = G.solid_grids(desc, resolution=16, coarse=8)
    r = values.shape[1]
    axes = [origin[0, i] + spacing[0] * np.arange(r) for i in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    np.testing.assert_allclose(values[0], np.linalg.norm(nodes - [0.3, -0.2, 0.1], axis=-1) / 0.7, rtol=1e-5)
    # the fine grid spans the sphere's diameter plus the coarse pass's margin, in `resolution` cells
    assert 1.4 / 16 * (1 - 1e-6) <= spacing[0] < 1.4 * 2 / 16


def test_grid_mesh_of_a_sphere_matches_closed_form():
    desc = _sphere(3, k0=0.49)[None]  # radius 0.7
    _, _, (vals, org, sp) = G.check_solids(desc, resolution=32)
    mesh = G.grid_mesh(vals[0], org[0], sp[0])
    assert mesh.is_watertight
    np.testing.assert_allclose(mesh.volume, 4 / 3 * np.pi * 0.7**3, rtol=0.02)
    assert 0.95 < shape_features(mesh)["phi"] <= 1.01


def test_targeted_ranges_take_feature_keys_and_aliases():
    assert G._feature_ranges({"sphericity": [0.5, 1], "V": (1, 2)}) == {"phi": (0.5, 1.0), "V": (1.0, 2.0)}
    with pytest.raises(ValueError, match=r"ranges.roundness: unknown feature 'roundness'.*phi \(sphericity\)"):
        G.targeted_generation(None, None, None, {"roundness": [0, 1]}, parent_mu=np.zeros((2, 3)), parent_desc=None,
                              count=1, max_candidates=1, batch=1, strength=0.0, quantile=0.25, resolution=8, coarse=8,
                              max_pieces=1)
    with pytest.raises(ValueError, match="given twice"):
        G._feature_ranges({"phi": [0, 1], "sphericity": [0, 1]})
    with pytest.raises(ValueError, match="low <= high"):
        G._feature_ranges({"C": [1, 0]})


def test_clip_negative_weights_and_arithmetic_closed_forms():
    d = np.array([[[-0.1, 1, 2, 3], [0.2, 0, 0, 0]]], np.float32)
    c = G.clip_negative_weights(d)
    assert c[0, 0, 0] == 0 and c[0, 1, 0] == np.float32(0.2) and d[0, 0, 0] < 0
    z1, z2, z3 = np.zeros(3), np.ones(3), np.full(3, 5.0)
    np.testing.assert_allclose(G.interpolate_latents(z1, z2, [0, 0.5, 1]), [[0] * 3, [0.5] * 3, [1] * 3])
    np.testing.assert_allclose(G.add_latents(z1, z2, z3, [0, 2]), [[5] * 3, [3] * 3])
    import jax

    nz = G.noise_latents(z3, [0.0, 1.0], jax.random.key(0))
    np.testing.assert_allclose(nz[0], z3)
    assert np.abs(nz[1] - z3).max() > 0
    mu = np.array([[1.0, 0], [2, 0], [3, 0], [4, 0]])
    np.testing.assert_allclose(G.attribute_direction(mu, np.array([0.1, 0.2, 0.3, 0.4]), 0.25), [3.0, 0])  # top {4} minus bottom {1}


def test_generate_stage_end_to_end(tmp_path):
    cfg = small_cfg(
        "train.steps=200", "generate.count=60", "generate.targeted.count=3", "generate.targeted.max_candidates=60",
        "generate.targeted.batch=30", "generate.targeted.ranges={sphericity:[0.5,1.0]}", "generate.mesh_resolution=24",
        "generate.validate.resolution=20",
    )
    av = toy_avatars(N=10)
    fake_stage(tmp_path, "serialize", {"avatars.npz": av.save})
    train_stage(cfg, StageContext(run_dir=tmp_path, stage="train"))
    write_manifest(tmp_path, "train")
    m = generate_stage(cfg, StageContext(run_dir=tmp_path, stage="generate"))
    clones = AvatarSet.load(tmp_path / "generate" / "clones.npz")
    # count asked is count delivered: rejected draws are made up by more rounds
    assert len(clones) == m["clones"] == 60 and m["accepted"] + m["rejected"] == m["sampled"] >= 60
    assert m["rejected"] == m["rejected_empty"] + m["rejected_pieces"] + m["rejected_copies"]
    assert m["acceptance_rate"] == pytest.approx(m["accepted"] / m["sampled"])
    assert np.all(clones.k >= 0) and clones.units == "mm"
    for op in ("noise", "interpolation", "addition"):
        folder = tmp_path / "generate" / "arithmetic" / op
        ops = AvatarSet.load(folder / "avatars.npz")
        assert len(ops) == 5
        assert (folder / "strip.png").stat().st_size > 1000
        # one STL per valid avatar (fewer only if one is thinner than the mesh grid)
        assert 0 < len(list(folder.glob("*.stl"))) <= int(ops.metrics["valid"].sum())
    assert 0 <= m["targeted_acceptance_rate"] <= 1
    assert m["targeted_candidates"] <= 60 and m["targeted_kept"] == min(3, m["targeted_accepted"])
    assert m["targeted_acceptance_rate"] == pytest.approx(m["targeted_accepted"] / m["targeted_candidates"])
    # a cap the acceptance rate cannot meet is a clear error naming the rate, not fewer clones
    with pytest.raises(ValueError, match=r"generate.count=60 clones asked, but generate.max_draws=80 reached.*"
                                         r"acceptance rate 0\.000.*no draw was accepted"):
        generate_stage(small_cfg("train.steps=200", "generate.count=60", "generate.max_draws=80", "generate.copy_factor=100",
                                 "generate.arithmetic.enabled=false", "generate.targeted.enabled=false",
                                 "generate.validate.resolution=20"),
                       StageContext(run_dir=tmp_path, stage="generate"))


def test_generate_refuses_a_model_of_another_size(tmp_path):
    cfg = small_cfg("train.steps=100")
    fake_stage(tmp_path, "serialize", {"avatars.npz": toy_avatars(N=6).save})
    train_stage(cfg, StageContext(run_dir=tmp_path, stage="train"))
    write_manifest(tmp_path, "train")
    with pytest.raises(ValueError, match="sizes"):
        generate_stage(small_cfg("model.latent=4"), StageContext(run_dir=tmp_path, stage="generate"))


def test_unmeasurable_candidate_is_not_accepted(monkeypatch):
    """A targeted-generation candidate whose grid mesh the features refuse is dropped, not fatal."""
    import mbgen.features
    import mbgen.generate as G

    real = mbgen.features.shape_features
    calls = []

    def picky(mesh, **kw):
        calls.append(1)
        if len(calls) == 1:
            raise ValueError("mesh: mesh is not closed (4 boundary edges)")
        return real(mesh, **kw)

    monkeypatch.setattr(mbgen.features, "shape_features", picky)
    desc = np.zeros((2, 1, 4))
    desc[:, 0, 0] = [1.0, 2.0]
    valid, table = G._feature_table(desc, ["phi"], resolution=24, coarse=16, max_pieces=1)
    assert valid.tolist() == [False, True]
    assert np.isnan(table[0, 0]) and abs(table[1, 0] - 1.0) < 0.02


@pytest.mark.parametrize("draw", [(), ("generate.prior=standard", "generate.factors=independent")],
                         ids=["default smoothed parents", "paper N(0, I) and fitted normals"])
def test_factored_model_draws_sizes_from_the_parents(tmp_path, draw):
    """train.size=factored: shapes at unit reach, each clone's reach with the parents' log-reach mean
    and spread: from their fitted log-normal, or (the default) its parent's, smoothed."""
    from mbgen.metaball import reach

    cfg = small_cfg("train.steps=100", "train.size=factored", "train.condition=none", "generate.count=200", *draw,
                    "generate.targeted.enabled=false",
                    "generate.validate.resolution=16", "generate.validate.max_pieces=null", "generate.mesh_resolution=16")
    av = toy_avatars(N=12)
    fake_stage(tmp_path, "serialize", {"avatars.npz": av.save})
    train_stage(cfg, StageContext(run_dir=tmp_path, stage="train"))
    write_manifest(tmp_path, "train")
    _, st, _ = T.load_model(tmp_path / "train" / "model")
    log_r = np.log(reach(av.physical().k))
    assert st.size == "factored" and st.log_reach == pytest.approx((log_r.mean(), log_r.std()), rel=1e-5)
    generate_stage(cfg, StageContext(run_dir=tmp_path, stage="generate"))
    clones = AvatarSet.load(tmp_path / "generate" / "clones.npz")
    got = np.log(clones.metrics["reach"])
    # 200 draws with the parents' mean m and spread s (fewer after rejection): the mean within 4
    # standard errors, the spread within 25 %
    assert abs(got.mean() - log_r.mean()) < 4 * log_r.std() / np.sqrt(len(got))
    assert got.std() == pytest.approx(log_r.std(), rel=0.25)
    # interpolation runs from parent 0 at its size to parent 1 at its size
    model, st, _ = T.load_model(tmp_path / "train" / "model")
    with np.load(tmp_path / "train" / "model" / "latents.npz") as z:
        mu, r = z["mu"], z["reach"]
    np.testing.assert_allclose(r, np.exp(log_r), rtol=1e-5)
    ends = G.decode_latents(model, st, mu[[0, 1]], r[[0, 1]])
    interp = AvatarSet.load(tmp_path / "generate" / "arithmetic" / "interpolation" / "avatars.npz")
    np.testing.assert_allclose(interp.k[[0, -1]], ends[..., 0], rtol=1e-4, atol=1e-9)
    # a joint model decodes physical sizes and refuses a reach
    joint = D.Standardizer.fit(av.vectors().reshape(12, -1, 4))
    with pytest.raises(ValueError, match="reach must be None"):
        T.decode(model, joint, mu[:1], np.ones(1))


def test_reject_copies_flags_resized_parents_and_keeps_new_shapes():
    parents = toy_avatars(N=12, seed=1).physical()
    pd_ = np.concatenate([parents.k[..., None], parents.centers], axis=-1)
    f = np.linspace(0.5, 2.0, 12)
    resized = pd_.copy()
    resized[..., 0] *= f[:, None] ** 2
    resized[..., 1:] *= f[:, None, None]
    assert G.reject_copies(resized, pd_, 0.25).all()
    other = toy_avatars(N=12, seed=2).physical()
    new = np.concatenate([other.k[..., None], other.centers], axis=-1)
    assert not G.reject_copies(new, pd_, 0.25).any()


def test_conditional_model_draws_aspects_and_decodes_what_it_is_given(tmp_path):
    """train.condition=aspect: the decoder reads each grain's aspect ratios beside z; clones draw them."""
    cfg = small_cfg("train.steps=1500", "train.size=factored", "train.condition=aspect", "train.recon_weight=1000",
                    "train.augment.rotations=0", "train.augment.shuffle=false", "train.slots=matched",
                    "generate.count=200", "generate.targeted.enabled=false", "generate.validate.resolution=16",
                    "generate.validate.max_pieces=null", "generate.mesh_resolution=16")
    av = toy_avatars(N=12)
    fake_stage(tmp_path, "serialize", {"avatars.npz": av.save})
    train_stage(cfg, StageContext(run_dir=tmp_path, stage="train"))
    write_manifest(tmp_path, "train")
    model, st, _ = T.load_model(tmp_path / "train" / "model")
    assert st.condition == "aspect" and model.cfg.condition == 2
    desc = av.physical().vectors().reshape(12, -1, 4)
    with np.load(tmp_path / "train" / "model" / "latents.npz") as z:
        mu, r, cond = z["mu"], z["reach"], z["cond"]
    np.testing.assert_allclose(cond, st.conditions(desc), atol=1e-6)
    # the decoder follows the aspects it is given: parent 0's z with the flattest parent's
    # aspects decodes flatter than with its own
    flat = int(np.argmin(D.principal_aspects(desc)[:, 1]))
    own, other = (D.principal_aspects(G.decode_latents(model, st, mu[:1], r[:1], cond[[i]]))[0, 1] for i in (0, flat))
    truth = D.principal_aspects(desc)[:, 1]
    assert other < own and abs(other - truth[flat]) < abs(own - truth[flat])
    with pytest.raises(ValueError, match="train.condition"):
        T.decode(model, st, mu[:1], r[:1])
    generate_stage(cfg, StageContext(run_dir=tmp_path, stage="generate"))
    clones = AvatarSet.load(tmp_path / "generate" / "clones.npz")
    assert len(clones) > 100
    # interpolation runs from parent 0 as it is to parent 1 as it is (z, size and aspects)
    ends = G.decode_latents(model, st, mu[[0, 1]], r[[0, 1]], cond[[0, 1]])
    interp = AvatarSet.load(tmp_path / "generate" / "arithmetic" / "interpolation" / "avatars.npz")
    np.testing.assert_allclose(interp.k[[0, -1]], ends[..., 0], rtol=1e-4, atol=1e-9)


def test_clone_factors_independent_is_the_old_draw_and_joint_draws_have_the_parents_shapes():
    av = toy_avatars(N=12)
    desc = av.physical().vectors().reshape(12, -1, 4)
    st = D.Standardizer.fit(desc, size="factored", condition="aspect")
    rng = np.random.default_rng(0)
    mu, logvar = rng.standard_normal((12, 8)), np.full((12, 8), -2.0)
    parents = dict(mu=mu, logvar=logvar, log_reach=rng.standard_normal(12), cond=st.conditions(desc))
    key = jax.random.key(5)
    z = rng.standard_normal((40, 8))
    old = G.sample_factors(st, key, 40)
    new = G.draw_clone_factors(st, key, z, kind="independent", **parents)
    for a, b in zip(old, new):
        np.testing.assert_array_equal(a, b)
    reach, cond = G.draw_clone_factors(st, key, z, kind="conditional", **parents)
    assert reach.shape == (40,) and np.all(reach > 0) and cond.shape == (40, 2)
    pick = np.arange(40) % 12
    reach, cond = G.draw_clone_factors(st, key, mu[pick], kind="parent", pick=pick, jitter=0.0, **parents)
    np.testing.assert_allclose(np.log(reach), parents["log_reach"][pick], rtol=1e-5)
    np.testing.assert_allclose(cond, parents["cond"][pick], rtol=1e-5, atol=1e-6)
    for kind in ("parent", "smoothed"):
        with pytest.raises(ValueError, match="generate.factors"):
            small_cfg(f"generate.factors={kind}", "generate.prior=standard")


def test_generate_stage_draws_factors_jointly_when_asked(tmp_path):
    cfg = small_cfg("train.steps=100", "generate.prior=standard", "generate.factors=conditional", "generate.count=20",
                    "generate.arithmetic.enabled=false", "generate.targeted.enabled=false",
                    "generate.validate.resolution=16", "generate.validate.max_pieces=null", "generate.mesh_resolution=16")
    fake_stage(tmp_path, "serialize", {"avatars.npz": toy_avatars(N=8).save})
    train_stage(cfg, StageContext(run_dir=tmp_path, stage="train"))
    write_manifest(tmp_path, "train")
    m = generate_stage(cfg, StageContext(run_dir=tmp_path, stage="generate"))
    clones = AvatarSet.load(tmp_path / "generate" / "clones.npz")
    assert len(clones) == m["clones"] == 20 and clones.meta["factors"] == "conditional"
    assert np.all(clones.metrics["reach"] > 0)


def test_sharded_generate_joins_the_shards_and_refuses_a_short_share(tmp_path, monkeypatch, caplog):
    # generate.num_shards=2: each shard draws and checks its own ceil(count / 2) clones into
    # generate/parts/ and leaves no clones.npz; a plain run joins them in shard order without
    # drawing; parts of other settings (another seed) are not taken
    base = ["train.steps=100", "generate.count=25", "generate.arithmetic.enabled=false",
            "generate.targeted.enabled=false", "generate.validate.resolution=20"]
    fake_stage(tmp_path, "serialize", {"avatars.npz": toy_avatars(N=8).save})
    train_stage(small_cfg(*base), StageContext(run_dir=tmp_path, stage="train"))
    write_manifest(tmp_path, "train")
    heads = []
    for shard in (0, 1):
        cfg = small_cfg(*base, f"generate.shard={shard}", "generate.num_shards=2")
        heads.append(generate_stage(cfg, StageContext(run_dir=tmp_path, stage="generate")))
        assert heads[-1]["complete"] == 0.0 and heads[-1]["clones"] == 13
    assert not (tmp_path / "generate" / "clones.npz").exists()
    parts = [AvatarSet.load(tmp_path / "generate" / "parts" / f"clones_shard{i:03d}of002.npz") for i in (0, 1)]
    # the two shards drew different clones
    assert not np.allclose(parts[0].centers[0], parts[1].centers[0])
    m = generate_stage(small_cfg(*base), StageContext(run_dir=tmp_path, stage="generate"))
    clones = AvatarSet.load(tmp_path / "generate" / "clones.npz")
    joined = np.concatenate([parts[0].centers, parts[1].centers])[:25]
    assert len(clones) == m["clones"] == 25
    np.testing.assert_array_equal(clones.centers, joined)
    assert m["sampled"] == heads[0]["sampled"] + heads[1]["sampled"]
    # another seed: the parts are not its draws, so it draws its own
    m2 = generate_stage(small_cfg(*base, "generate.seed=5"), StageContext(run_dir=tmp_path, stage="generate"))
    other = AvatarSet.load(tmp_path / "generate" / "clones.npz")
    assert m2["clones"] == 25 and not np.array_equal(other.centers, joined)
    # parts written by other code (an edited checkout of the same version number) are not joined either
    import mbgen.pipeline

    monkeypatch.setattr(mbgen.pipeline, "_CODE_VERSION", mbgen.pipeline.code_version() + "-edited")
    with caplog.at_level(logging.WARNING, logger="mbgen"):
        m3 = generate_stage(small_cfg(*base), StageContext(run_dir=tmp_path, stage="generate"))
    assert m3["clones"] == 25 and not np.array_equal(AvatarSet.load(tmp_path / "generate" / "clones.npz").centers, joined)
    # and it says so
    assert "2 shard parts" in caplog.text and "other mbgen code; ignored" in caplog.text
    # a shard whose share of max_draws cannot deliver its share is a clear error naming the shard
    with pytest.raises(ValueError, match=r"shard 1 of 2: 13 of generate.count=25 clones asked, but its share of "
                                         r"generate.max_draws=26 \(13\) reached"):
        generate_stage(small_cfg(*base, "generate.max_draws=26", "generate.copy_factor=100", "generate.shard=1",
                                 "generate.num_shards=2"), StageContext(run_dir=tmp_path, stage="generate"))


def test_select_matched_spreads_a_narrow_pool_as_the_parents(monkeypatch):
    # the descriptors are given (`match_descriptors`, the choice under `select_matched`), so the choice
    # itself is tested: the pool is 0.7x as wide as the parents (decoded clones are narrower), and the chosen
    # clones come back near the parents' mean and spread (a pool of 5x holds too few clones in the
    # tails to come all the way: 0.86-0.92 of the spread with the default targets, 0.84-0.88 with a fitted normal); neither the pool's first ones (too narrow)
    # nor its most extreme ones would
    rng = np.random.default_rng(0)
    sp = rng.normal([0.0, 1.0, -2.0], [1.0, 0.5, 2.0], (300, 3))
    s = rng.normal([0.0, 1.0, -2.0], [0.7, 0.35, 1.4], (1500, 3))

    def close_to_parents(idx):
        ratio = s[idx].std(0) / sp.std(0)
        shift = np.abs(s[idx].mean(0) - sp.mean(0)) / sp.std(0)
        return np.all((ratio > 0.8) & (ratio < 1.2)) and np.all(shift < 0.15)

    idx = G.match_descriptors(s, sp, 300, seed=0)
    assert len(idx) == len(set(idx.tolist())) == 300 and np.all(np.diff(idx) > 0) and idx.max() < 1500
    assert close_to_parents(idx)
    assert not close_to_parents(np.arange(300))
    assert not close_to_parents(np.argsort(-np.abs(s - s.mean(0)).sum(1))[:300])
    np.testing.assert_array_equal(idx, G.match_descriptors(s, sp, 300, seed=0))
    # in blocks (a large count), each against its own share of the pool: one-to-one, as close
    monkeypatch.setattr(G, "SELECT_BLOCK", 70)
    blocked = G.match_descriptors(s, sp, 300, seed=0)
    assert len(set(blocked.tolist())) == 300 and close_to_parents(blocked)
    # an avatar with no sphericity (cannot be meshed) is never chosen
    s[:1000, 2] = np.nan
    few = G.match_descriptors(s, sp, 300, seed=0)
    assert few.min() >= 1000 and len(set(few.tolist())) == 300
    with pytest.raises(ValueError, match="500 of a pool of 1400 avatars can be meshed, fewer than 550"):
        G.match_descriptors(s[100:], sp, 550, seed=0)
    with pytest.raises(ValueError, match="a pool of 30 avatars cannot give 40"):
        G.match_descriptors(s[:30], sp, 40, seed=0)
    with pytest.raises(ValueError, match="at least 2 measurable parents"):
        G.match_descriptors(s, sp[:1], 10, seed=0)


def test_descriptor_targets_keep_the_parents_mean_and_covariance_and_their_clusters():
    # two clusters of parents, correlated within: a smoothed bootstrap keeps their mean and sample
    # covariance (ddof 1) and leaves the gap between the clusters nearly empty; a fitted normal fills it
    rng = np.random.default_rng(3)
    sp = np.concatenate([rng.normal([-2.0, 0.0], 0.3, (6, 2)), rng.normal([2.0, 1.0], 0.3, (6, 2))])
    drawn = {j: G.descriptor_targets(sp, 200_000, np.random.default_rng(0), jitter=j) for j in (0.25, 0.5, None)}
    for t in drawn.values():
        np.testing.assert_allclose(t.mean(0), sp.mean(0), atol=0.01)
        np.testing.assert_allclose(np.cov(t, rowvar=False), np.cov(sp, rowvar=False), rtol=0.02, atol=0.005)
    gap = {j: np.mean(np.abs(t[:, 0]) < 0.5) for j, t in drawn.items()}
    assert gap[0.25] < 0.25 * gap[None] and gap[0.5] < 0.7 * gap[None]
    # jitter 0: the parents themselves; a negative jitter is refused
    assert {tuple(r) for r in G.descriptor_targets(sp, 50, rng, jitter=0.0)} <= {tuple(r) for r in sp}
    for bad in (-1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="jitter must be finite and >= 0"):
            G.descriptor_targets(sp, 5, rng, jitter=bad)


def test_selection_descriptors_are_the_mesh_aspects_the_sphericity_and_the_log_volume():
    avatars = toy_avatars(N=4)
    desc = np.concatenate([avatars.k[..., None], avatars.centers], axis=-1)
    s = G.selection_descriptors(desc)
    assert s.shape == (4, 4)
    # the evaluate stage's CSF, phi and V at the same mesh resolution
    from mbgen.features import shape_features_many
    f = shape_features_many(avatars, resolution=48, details=True)
    np.testing.assert_allclose(s[:, 0], f["L_s"] / f["L_i"], rtol=1e-12)
    np.testing.assert_allclose(s[:, 1], f["L_i"] / f["L_l"], rtol=1e-12)
    np.testing.assert_allclose(s[:, 0] * np.sqrt(s[:, 1]), f["CSF"], rtol=1e-9)
    np.testing.assert_allclose(s[:, 2], f["phi"], rtol=1e-12)
    np.testing.assert_allclose(s[:, 3], np.log(f["V"]), rtol=1e-12)
    assert np.all((s[:, :2] > 0) & (s[:, :2] <= 1))
    # the volume is the avatar's own: twice the size is log 8 more, the same shape
    big = desc.copy()
    big[..., 0] *= 4.0  # k is a squared radius
    big[..., 1:] *= 2.0
    s2 = G.selection_descriptors(big)
    np.testing.assert_allclose(s2[:, 3] - s[:, 3], np.log(8.0), atol=2e-3)
    np.testing.assert_allclose(s2[:, :3], s[:, :3], atol=2e-3)
    # an empty solid cannot be meshed: a row of NaN
    speck = _sphere(desc.shape[1], k0=0.0)[None]
    assert np.isnan(G.selection_descriptors(speck)).all()


# a generate stage's settings small enough for a test, on a model `_trained` made
STAGE_BASE = ["train.steps=100", "generate.arithmetic.enabled=false", "generate.targeted.enabled=false",
              "generate.validate.resolution=16", "generate.mesh_resolution=16"]


def _trained(tmp_path, *extra) -> list[str]:
    """A model trained on 8 toy avatars in tmp_path (train/ finished); returns the overrides used."""
    base = [*STAGE_BASE, *extra]
    fake_stage(tmp_path, "serialize", {"avatars.npz": toy_avatars(N=8).save})
    train_stage(small_cfg(*base), StageContext(run_dir=tmp_path, stage="train"))
    write_manifest(tmp_path, "train")
    return base


def test_generate_stage_chooses_from_a_pool_by_default(tmp_path, monkeypatch):
    import mbgen.stages.generate as stage

    base = _trained(tmp_path, "generate.count=20")
    plain = generate_stage(small_cfg(*base, "generate.select=none"), StageContext(run_dir=tmp_path, stage="generate"))
    assert plain["pooled"] == plain["clones"] == 20 and plain["select_seconds"] == 0
    calls = []

    def spy(desc, parent_desc, count, seed, jitter, workers):
        calls.append((np.array(desc), jitter, workers, select(desc, parent_desc, count, seed, jitter=jitter, workers=workers)))
        return calls[-1][-1]

    select = stage.select_matched
    monkeypatch.setattr(stage, "select_matched", spy)
    m = generate_stage(small_cfg(*base, "generate.select=matched", "generate.select_pool=3", "generate.select_jitter=0.25"),
                       StageContext(run_dir=tmp_path, stage="generate"))
    chosen = AvatarSet.load(tmp_path / "generate" / "clones.npz")
    assert len(chosen) == m["clones"] == 20 and m["pooled"] == 60 and m["accepted"] >= 60
    assert chosen.meta["select"] == "matched" and chosen.meta["pooled"] == 60
    # what is delivered is the pool's rows the selection named, in the pool's order
    (pool, jitter, workers, idx), = calls
    # the pool is meshed by as many processes as the evaluate stage's features (generate.workers)
    assert len(pool) == 60 and jitter == 0.25 and workers == small_cfg(*base).evaluate.workers
    np.testing.assert_array_equal(chosen.centers, pool[idx, :, 1:])
    np.testing.assert_array_equal(chosen.k, pool[idx, :, 0])
    with pytest.raises(ValueError, match="generate.select"):
        small_cfg(*base, "generate.select=best")
    assert chosen.meta["select_pool"] == 3.0 and chosen.meta["select_jitter"] == 0.25
    # the default is the choice, from 5x the count, towards the smoothed targets; null is the fitted normal
    g = small_cfg(*base).generate
    assert (g.select, g.select_pool, g.select_jitter) == ("matched", 5.0, 0.5)
    assert small_cfg(*base, "generate.select_jitter=null").generate.select_jitter is None
    assert small_cfg(*base, "generate.workers=3").generate.workers == 3
    assert small_cfg(*base, "evaluate.workers=3").generate.workers == 3
    with pytest.raises(ValueError, match="generate.workers"):
        small_cfg(*base, "generate.workers=0")
    for bad in ("-0.5", "inf"):
        with pytest.raises(ValueError, match="generate.select_jitter"):
            small_cfg(*base, f"generate.select_jitter={bad}")
    for bad in ("0", "-1", "inf"):
        with pytest.raises(ValueError, match="generate.select_spread"):
            small_cfg(*base, f"generate.select_spread={bad}")


def test_widen_factors_scales_each_factors_deviation_from_the_parents_mean():
    rng = np.random.default_rng(3)
    parent_log_reach, parent_cond = rng.normal(0.5, 0.2, 12), rng.normal([0.0, 1.0], [1.0, 0.5], (12, 2))
    reach, cond = np.exp(rng.normal(0.5, 0.2, 400)), rng.normal(0.0, 1.0, (400, 2)).astype(np.float32)
    assert G.widen_factors(reach, cond, parent_log_reach, parent_cond, 1.0) == (reach, cond)
    wide_reach, wide_cond = G.widen_factors(reach, cond, parent_log_reach, parent_cond, 1.5)
    np.testing.assert_allclose(np.log(wide_reach) - parent_log_reach.mean(),
                               1.5 * (np.log(reach) - parent_log_reach.mean()), rtol=1e-12)
    np.testing.assert_allclose(wide_cond - parent_cond.mean(0), 1.5 * (cond - parent_cond.mean(0)), rtol=1e-5, atol=1e-6)
    assert wide_cond.dtype == np.float32 and wide_cond.shape == cond.shape
    # a joint (no reach) or unconditional (no conditions) model: nothing to widen there
    assert G.widen_factors(None, None, np.zeros(12), np.zeros((12, 0)), 1.5) == (None, None)


def test_generate_stage_widens_only_the_pools_factors(tmp_path, monkeypatch):
    import mbgen.stages.generate as stage

    base = _trained(tmp_path, "generate.count=10")
    spreads = []

    def spy(reach, cond, parent_log_reach, parent_cond, spread):
        # what it returns is what is decoded: a reach 100x the widened one marks it in clones.npz
        spreads.append(spread)
        wide_reach, wide_cond = widen(reach, cond, parent_log_reach, parent_cond, spread)
        return 100.0 * wide_reach, wide_cond

    widen = stage.widen_factors
    monkeypatch.setattr(stage, "widen_factors", spy)
    with np.load(tmp_path / "train" / "model" / "latents.npz") as zf:
        biggest = float(np.max(zf["reach"]))
    # without a pool (select=none), or a pool no larger than count, the clones are the draw's own
    for plain in (["generate.select=none"], ["generate.select_pool=1"]):
        generate_stage(small_cfg(*base, *plain, "generate.select_spread=1.5"), StageContext(run_dir=tmp_path, stage="generate"))
        clones = AvatarSet.load(tmp_path / "generate" / "clones.npz")
        assert spreads == [] and clones.meta["select_spread"] == 1.0 and clones.metrics["reach"].max() < 10 * biggest
    m = generate_stage(small_cfg(*base, "generate.select_pool=2", "generate.select_spread=1.5"),
                       StageContext(run_dir=tmp_path, stage="generate"))
    assert spreads and set(spreads) == {1.5} and m["pooled"] == 20
    chosen = AvatarSet.load(tmp_path / "generate" / "clones.npz")
    assert chosen.meta["select_spread"] == 1.5 and chosen.metrics["reach"].min() > 10 * biggest


def test_a_small_set_is_trained_and_drawn_as_small_set_says(tmp_path):
    """At most small_set.max_parents parents: the train stage stops on novelty and parks inactive
    points, and records it with the model; the generate stage draws that model's clones from N(0, I),
    factors read through z, from a wider pool. One parent more: the settings as composed."""
    import json

    base = [*STAGE_BASE, "generate.count=10", "generate.select_pool=2"]
    fake_stage(tmp_path, "serialize", {"avatars.npz": toy_avatars(N=8).save})
    small = small_cfg(*base, "small_set.max_parents=8")
    ctx = StageContext(run_dir=tmp_path, stage="train")
    assert train_stage(small, ctx)["small_set"] == 1.0
    # the run's params are the composed config; what the stage ran with is tagged beside them
    assert ctx.tags["train/effective.train.inactive"] == "park" and ctx.tags["train/effective.generate.prior"] == "standard"
    write_manifest(tmp_path, "train")
    meta = json.loads((tmp_path / "train" / "model" / "config.json").read_text())
    assert meta["parents"] == 8 and meta["small_set"]["train.novelty_stop.enabled"] is True
    assert meta["novelty_checks"]  # the checks ran (one at the last step)
    assert meta["train"]["inactive"] == "park" and meta["train"]["novelty_stop"]["enabled"] is True
    assert meta["train"]["augment"]["stretches"] == 9 and meta["small_set"]["train.augment.stretches"] == 9
    assert (meta["train"]["novelty_stop"]["prior"], meta["train"]["novelty_stop"]["factors"]) == ("standard", "conditional")
    gctx = StageContext(run_dir=tmp_path, stage="generate")
    assert generate_stage(small, gctx)["small_set"] == 1.0
    clones = AvatarSet.load(tmp_path / "generate" / "clones.npz").meta
    assert (clones["prior"], clones["factors"], clones["select_spread"]) == ("standard", "conditional", 1.25)
    # the generate run is tagged with what the model was trained with, its record, not what the config says now
    assert gctx.tags["generate/effective.train.augment.stretches"] == "9"
    assert gctx.tags["generate/effective.generate.select_spread"] == "1.25"
    path = tmp_path / "train" / "model" / "config.json"
    record = json.loads(path.read_text())
    path.write_text(json.dumps({**record, "small_set": {k: v for k, v in record["small_set"].items()
                                                        if k != "train.augment.stretches"}}))
    write_manifest(tmp_path, "train")
    gctx = StageContext(run_dir=tmp_path, stage="generate")
    generate_stage(small, gctx)
    assert "generate/effective.train.augment.stretches" not in gctx.tags
    assert gctx.tags["generate/effective.train.inactive"] == "park"
    m = generate_stage(small_cfg(*base, "small_set.max_parents=7"), StageContext(run_dir=tmp_path, stage="generate"))
    clones = AvatarSet.load(tmp_path / "generate" / "clones.npz").meta
    assert m["small_set"] == 0.0 and (clones["prior"], clones["factors"], clones["select_spread"]) == ("aggregate", "smoothed", 1.0)
    # a model trained as composed is drawn as composed, whatever small_set says now
    import shutil

    shutil.rmtree(tmp_path / "train")
    train_stage(small_cfg(*base), StageContext(run_dir=tmp_path, stage="train"))
    write_manifest(tmp_path, "train")
    assert json.loads((tmp_path / "train" / "model" / "config.json").read_text())["small_set"] == {}
    m = generate_stage(small, StageContext(run_dir=tmp_path, stage="generate"))
    assert m["small_set"] == 0.0 and AvatarSet.load(tmp_path / "generate" / "clones.npz").meta["prior"] == "aggregate"
    # so is a model saved before the record (every such model was trained as composed)
    path.write_text(json.dumps({k: v for k, v in json.loads(path.read_text()).items() if k != "small_set"}))
    write_manifest(tmp_path, "train")
    assert generate_stage(small, StageContext(run_dir=tmp_path, stage="generate"))["small_set"] == 0.0
