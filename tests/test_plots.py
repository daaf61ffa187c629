"""Pictures: each file is a non-empty image of the size its function promises."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from mbgen import AvatarSet, Metaball
from mbgen.pipeline import write_manifest
from mbgen.plots import gallery, loss_curves, make_gallery, mesh_strip, prior_intervals


@pytest.fixture(scope="module")
def meshes():
    sphere = Metaball(np.array([1.0]), np.zeros((1, 3))).mesh(16)
    pair = Metaball(np.array([1.0, 0.5]), np.array([[0.0, 0, 0], [1.1, 0, 0]])).mesh(16)
    return [sphere, pair, sphere]


def _check_png(path, width, height):
    img = mpimg.imread(path)
    assert img.shape[:2] == (height, width)
    rgb = img[..., :3]
    # not blank: some pixels are shaded (neither white nor one flat colour)
    assert rgb.std() > 0.02 and (rgb.min(axis=-1) < 0.9).mean() > 0.01


def test_mesh_strip(meshes, tmp_path):
    path = mesh_strip(meshes, ["a", "b", "c"], tmp_path / "strip.png", panel=1.5, dpi=80)
    _check_png(path, 3 * 120, 120)


def test_gallery(meshes, tmp_path):
    path = gallery(meshes[:2], meshes, tmp_path / "g.png", panel=1.0, dpi=100)
    _check_png(path, 300, 200)


def test_loss_curves(tmp_path):
    steps = np.arange(50)
    history = {"step": steps, "recon": 1.0 / (1 + steps), "kl": 0.1 + 0 * steps, "beta": np.minimum(steps / 25, 1.0)}
    _check_png(loss_curves(history, tmp_path / "loss.png", width=5, height=3, dpi=100), 500, 300)
    rows = [{k: v[i] for k, v in history.items()} for i in range(50)]
    _check_png(loss_curves(rows, tmp_path / "loss2.png", width=5, height=3, dpi=100), 500, 300)
    with pytest.raises(ValueError, match="lacks columns"):
        loss_curves({"step": steps}, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_bad_strip_input(meshes, tmp_path):
    with pytest.raises(ValueError, match="2 labels for 3 meshes"):
        mesh_strip(meshes, ["a", "b"], tmp_path / "s.png")


def test_make_gallery(tmp_path):
    rng = np.random.default_rng(0)
    for stage, name, n in (("serialize", "avatars.npz", 3), ("generate", "clones.npz", 5)):
        (tmp_path / stage).mkdir()
        AvatarSet(k=rng.uniform(0.2, 0.5, (n, 3)), centers=rng.normal(0, 0.3, (n, 3, 3))).save(tmp_path / stage / name)
        write_manifest(tmp_path, stage)
    path = make_gallery(tmp_path, count=4, resolution=12, panel=1.0, dpi=50)
    assert path == tmp_path / "gallery.png"
    _check_png(path, 200, 100)


def test_make_gallery_needs_finished_stages(tmp_path):
    with pytest.raises(FileNotFoundError, match="serialize"):
        make_gallery(tmp_path)


def test_prior_intervals_take_a_mean_an_ulp_outside_its_interval(tmp_path):
    """A stuck chain's constant float32 draws: their mean lies an ulp outside their own quantiles."""
    draws = np.full((20, 3), 0.7, np.float32)
    lo, hi = np.quantile(draws, [0.025, 0.975], axis=0)
    table = pd.DataFrame({"dim": np.arange(3), "active": [True, True, False]})
    for key in ("loc", "scale"):
        table[f"{key}_mean"], table[f"{key}_lo"], table[f"{key}_hi"] = draws.mean(0), lo, hi
    table["loc_outside"], table["scale_outside"] = True, True
    assert (table["loc_mean"] > table["loc_hi"]).any() or (table["loc_mean"] < table["loc_lo"]).any()
    assert prior_intervals(table, tmp_path / "intervals.png").exists()
