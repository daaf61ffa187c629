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
