"""The parents-vs-clones density figure (paper Figs. 13-16): files written, headless, NaN-safe."""

import numpy as np
import pandas as pd

from mbgen.features import FEATURES
from mbgen.plots import feature_densities


def test_feature_densities_writes_png_and_pdf(tmp_path):
    rng = np.random.default_rng(0)
    parents = pd.DataFrame(rng.normal(1.0, 0.1, (30, len(FEATURES))), columns=FEATURES)
    clones = pd.DataFrame(rng.normal(1.05, 0.1, (200, len(FEATURES))), columns=FEATURES)
    clones.iloc[3] = np.nan  # an unmeasurable clone
    clones["V"] = 2.0  # a population without spread: histogram only, no KDE
    paths = feature_densities(parents, clones, tmp_path / "densities", units="mm")
    assert [p.name for p in paths] == ["densities.png", "densities.pdf"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert paths[1].read_bytes()[:5] == b"%PDF-"
    assert not list(tmp_path.glob("*.tmp"))


def test_feature_densities_show_every_feature_with_its_unit(tmp_path, monkeypatch):
    from mbgen import plots

    shown = []
    monkeypatch.setattr(plots, "_save", lambda fig, path, *a, **k: shown.append([ax.get_xlabel() for ax in fig.axes]) or path)
    rng = np.random.default_rng(0)
    parents = pd.DataFrame(rng.normal(1.0, 0.1, (10, len(FEATURES))), columns=FEATURES)
    feature_densities(parents, parents, tmp_path / "d", units="mm", formats=("png",))
    labels = [x for x in shown[0] if x]
    assert len(labels) == len(FEATURES)
    assert "nominal diameter $D_n$ (mm)" in labels and "projected-area diameter $D_s$ (mm)" in labels
    assert labels[0] == "sphericity $\\phi$"
