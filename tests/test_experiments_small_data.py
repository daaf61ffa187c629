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


# about 2 min on the shared 2-core VM (a training, the validity check and the features)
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
