"""experiments/small_data/measure.py and summary.py on a tiny trained model."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from vae_helpers import fake_stage, small_cfg, toy_avatars

from mbgen.pipeline import StageContext
from mbgen.stages.train import run as train_stage

HERE = Path(__file__).resolve().parents[1] / "experiments" / "small_data"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"small_data_{name}", HERE / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# about 2-3 min on the shared 2-core VM (a training, the validity check, the features, pieces.py)
@pytest.mark.slow
def test_measure_and_summary_on_a_tiny_model(tmp_path, capsys):
    fake_stage(tmp_path, "serialize", {"avatars.npz": toy_avatars(N=8).save})
    train_stage(small_cfg("train.steps=200"), StageContext(run_dir=tmp_path, stage="train"))
    out = tmp_path / "m.json"
    (res,) = _load("measure").main([str(tmp_path), "--count", "12", "--features", "3", "--resolution", "16", "--out", str(out)])
    assert res["drawn"] == 12 and 0 <= res["copies"] <= res["valid"] <= 12 and res["dims"] == 8
    assert 0 <= res["active_units"] <= 8 and isinstance(res["collapse"], bool)
    np.testing.assert_allclose(res["rejected_of_drawn"], (12 - res["valid"] + res["copies"]) / 12)
    assert json.loads(out.read_text())[0]["valid"] == res["valid"]
    if res["features"]["n"] >= 2:
        assert np.isfinite(res["features"]["errors"]["V"]["mean"])
    capsys.readouterr()
    _load("summary").main([f"tiny={out},{out}"])
    table = capsys.readouterr().out
    assert "| tiny | 2 |" in table and "collapse flag" in table
    assert "| model | seeds | A |" in table  # the feature table of results with features
    (diag,) = _load("pieces").main([str(tmp_path), "--count", "6", "--per-parent", "1", "--scales", "1",
                                    "--temperatures", "0.5"])
    names = [s["set"] for s in diag["sets"]]
    assert names == ["parents", "recon mu", "recon q", "standard", "standard t0.5", "aggregate s1"]
    assert diag["inactive"] == "keep" and all(0 <= s["pieces"] <= s["drawn"] for s in diag["sets"])


def test_piece_anatomy_finds_the_detached_points():
    pieces = _load("pieces")
    body = [[0.2, 0.0, 0.0, 0.0], [0.2, 0.3, 0.0, 0.0], [0.2, 0.0, 0.3, 0.0]]
    one = np.array(body + [[0.0, 5.0, 5.0, 5.0]], np.float32)  # an inactive point counts for nothing
    two = np.array(body + [[0.004, 2.0, 0.0, 0.0]], np.float32)  # a speck far out: its own piece
    a1, a2 = pieces.piece_anatomy(np.stack([one, two]), fine=24)
    assert a1["pieces"] == 1 and len(a1["detached"]) == 0 and sorted(a1["main"]) == [0, 1, 2]
    assert a2["pieces"] == 2 and list(a2["detached"]) == [3] and a2["detached_volume"] < 0.01
    st = pieces.point_stats(two[None], [a2["detached"]], [a2["main"]])
    np.testing.assert_allclose(st["share"], [0.004 / 0.604], rtol=1e-5)
    np.testing.assert_allclose(st["dist"], [1.7 / np.sqrt(0.604)], rtol=1e-5)
    assert list(st["slot"]) == [3]


def test_pool_choice_measures_solidity_and_redoes_the_choice_with_every_cost(tmp_path, capsys):
    """pool_choice.py: the hull measures (a convex blob near 1, two apart blobs well under it) and
    `compare` on a small pool, every cost choosing `count` distinct measurable clones."""
    from mbgen.bench import bench_avatars

    pc = _load("pool_choice")
    one = np.array([[[1.0, 0.0, 0.0, 0.0]]])
    two = np.array([[[1.0, -1.2, 0.0, 0.0], [1.0, 1.2, 0.0, 0.0]]])
    (solid_one, area_one), (solid_two, _) = pc.hull_measures(one)[0], pc.hull_measures(two)[0]
    assert 0.98 < solid_one <= 1.0 and 0.98 < area_one <= 1.0 and solid_two < 0.9
    assert np.isnan(pc.hull_measures(np.zeros((1, 3, 4)))).all()  # nothing to mesh: NaN
    pool, parents = bench_avatars(60, n=8, rng=1), bench_avatars(10, n=8, rng=2)
    desc = lambda a: np.concatenate([a.k[..., None], a.centers], axis=-1)  # noqa: E731
    np.savez(tmp_path / "pool.npz", desc=desc(pool), parent_desc=desc(parents))
    pc.compare([str(tmp_path)], count=20)
    out = capsys.readouterr().out
    assert "the pool's C std" in out and all(f"| {name} |" in out for name in pc.COSTS)
    s, sp, _, _ = pc.measured(str(tmp_path))
    h, hp = pc.hulls(str(tmp_path))
    assert h.shape == (60, 2) and hp.shape == (10, 2) and (tmp_path / "pool_hull.npz").exists()
    chosen = pc.choose(np.hstack([s, h[:, :1]]), np.hstack([sp, hp[:, :1]]), 20, 0)
    assert len(set(chosen)) == 20 and np.isfinite(s[chosen]).all()
    # a fifth column, and a weight on it, steer the choice: parents high in it get pool rows high in it
    rng = np.random.default_rng(0)
    s5, sp5 = rng.normal(size=(400, 4)), rng.normal(size=(10, 4))
    e, ep = rng.uniform(0, 1, (400, 1)), rng.uniform(0.8, 1.0, (10, 1))
    plain = e[pc.choose(s5, sp5, 40, 0), 0]
    weighted = e[pc.choose(np.hstack([s5, e]), np.hstack([sp5, ep]), 40, 0, w=[1, 1, 1, 1, 10]), 0]
    assert plain.mean() < 0.65 and weighted.mean() > 0.75 and np.median(weighted) > 0.8
