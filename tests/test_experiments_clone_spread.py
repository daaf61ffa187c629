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


def test_mix_probe_keeps_the_parents_mean_and_covariance_and_leaves_every_parent():
    """mix_probe.py's draw: with E[t^2] = E[t] the mixes' mean and covariance are the parents'
    (population covariance) for anything linear in the descriptors, and |t| >= a keeps every mix off its
    parent. Checked on the log reach and a control point's position, no weight clipped."""
    spec = importlib.util.spec_from_file_location("mix_probe", SCRIPT.parent / "mix_probe.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(3)
    N, n = 7, 5
    x = np.concatenate([np.full((N, n, 1), 1.0 / n), rng.normal(size=(N, n, 3))], axis=-1)  # unit reach: sqrt(sum k) = 1
    log_r = rng.normal(size=N)
    a, b = 0.25, 0.5
    d = mod.mixes(x, log_r, 200_000, a, b, seed=0)
    lr = np.log(np.sqrt(d[..., 0].sum(-1)))  # all weights equal and positive: none clipped
    assert abs(lr.mean() - log_r.mean()) < 0.01 and abs(lr.var() / log_r.var() - 1) < 0.02
    pos = d[:, 0, 1:] / np.exp(lr)[:, None]  # slot 0's position at unit reach
    ref = x[:, 0, 1:]
    assert np.allclose(pos.mean(0), ref.mean(0), atol=0.02)
    assert np.allclose(np.cov(pos.T), np.cov(ref.T, ddof=0), atol=0.03)
    # every mix is at least a of the way from its parent i towards (or away from) j: none sits on a parent
    dist = np.min(np.linalg.norm(pos[:, None] - ref[None], axis=-1), axis=1)
    assert dist.min() > 0.05
