"""experiments/clone_spread/run.py on a tiny trained model: every latent set is decoded, checked and compared."""

import importlib.util
from pathlib import Path

import numpy as np
from vae_helpers import fake_stage, small_cfg, toy_avatars

from mbgen.features import FEATURES
from mbgen.pipeline import StageContext, write_manifest
from mbgen.stages.train import run as train_stage

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "clone_spread" / "run.py"


def test_clone_spread_diagnostic_on_a_tiny_model(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("clone_spread", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    fake_stage(tmp_path, "serialize", {"avatars.npz": toy_avatars(N=8).save})
    train_stage(small_cfg("train.steps=200"), StageContext(run_dir=tmp_path, stage="train"))
    write_manifest(tmp_path, "train")
    out = tmp_path / "spread.json"
    res = mod.main([str(tmp_path), "--count", "8", "--seeds", "0", "1", "--scales", "1", "2", "--resolution", "16",
                    "--workers", "1", "--check", "12", "8", "16", "--out", str(out)])
    assert out.exists() and set(res) == {0, 1}
    sets = {"recon", "standard", "standard conditional"} | {
        f"{a}{b}" for a in ("aggregate", "aggregate x2") for b in ("", " parent j0.25", " conditional")}
    assert set(res[0]["info"]) == sets
    assert set(res[0]["errors"]) == sets | {f"{s} delivered" for s in sets}
    for name, info in res[0]["info"].items():
        assert info["drawn"] == 8 and 0 <= info["copies"] <= info["valid"] <= 8
        if info["valid"] >= 2:
            assert np.isfinite([res[0]["errors"][name][k]["std"] for k in FEATURES]).all()
    # reconstructions of the parents with their own sizes sit near the parents: most are copies
    assert res[0]["info"]["recon"]["copy_rate"] >= res[0]["info"]["standard"]["copy_rate"]
    assert set(res[0]["conditional_r2"]) == {"0"} and len(res[0]["conditional_r2"]["0"]) == 3
    printed = capsys.readouterr().out
    assert "| feature | recon: mean % / std % / KS p" in printed and "| aggregate x2 |" in printed
