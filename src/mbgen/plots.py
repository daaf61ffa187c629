"""Every figure of mbgen (matplotlib, Agg backend: headless, no display needed).

Each area keeps its functions together in one block under a comment header.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["feature_densities"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)  # headless; a user's own interactive backend is left alone if set
    import matplotlib.pyplot as plt

    return plt


def _save(fig, stem: Path, formats: Sequence[str]) -> list[Path]:
    from mbgen.metaball import _atomic_write

    paths = []
    for fmt in formats:
        path = Path(f"{stem}.{fmt}")
        _atomic_write(path, lambda t, f=fmt: fig.savefig(t, format=f, dpi=150, bbox_inches="tight"))
        paths.append(path)
    return paths


# ---------------------------------------------------------------------------------------------
# evaluate: parents vs clones feature distributions (paper Figs. 13-16)
# ---------------------------------------------------------------------------------------------

_LABELS = {
    "phi": r"sphericity $\phi$",
    "C": r"circularity $C$",
    "Dns": r"$D_{ns} = D_n / D_s$",
    "CSF": r"Corey shape factor $CSF$",
    "V": r"volume $V$",
    "A": r"surface area $A$",
    "Dn": r"nominal diameter $D_n$",
    "Ds": r"projected-area diameter $D_s$",
}
_POWER = {"A": "²", "V": "³", "Dn": "", "Ds": ""}


def feature_densities(
    parents,
    generated,
    stem,
    *,
    features: Sequence[str] = ("phi", "C", "Dns", "CSF", "V", "A"),
    label: str = "clones",
    units: str = "",
    bins: int = 30,
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
    """Probability densities of each feature, parents vs a generated population (paper Figs. 13-16).

    One panel per feature (two rows of three for the paper's six): density histograms of both
    populations with a Gaussian kernel density estimate over each.

    Parameters
    ----------
    parents, generated : pandas.DataFrame
        Feature tables (columns as in `mbgen.features.FEATURES`).
    stem : path
        Output path without suffix; one file per format is written, atomically.
    features : sequence of str
        Panels, in order.
    label : str
        Legend name of the generated population.
    units : str
        Length unit, for the axis labels of A, V, D_n, D_s.
    bins : int
        Histogram bins over the common range of both populations.
    formats : sequence of str
        Matplotlib output formats.

    Returns
    -------
    list of Path
        The written files.
    """
    from scipy import stats

    plt = _pyplot()
    cols = 3
    rows = int(np.ceil(len(features) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False)
    for ax, key in zip(axes.flat, features):
        p = parents[key].to_numpy(dtype=float)
        g = generated[key].to_numpy(dtype=float)
        p, g = p[np.isfinite(p)], g[np.isfinite(g)]
        both = np.concatenate([p, g])
        lo, hi = (both.min(), both.max()) if len(both) else (0.0, 1.0)
        pad = 0.05 * (hi - lo) if hi > lo else 0.5 * max(abs(lo), 1e-12)
        edges = np.linspace(lo - pad, hi + pad, bins + 1)
        grid = np.linspace(edges[0], edges[-1], 256)
        for x, name, colour in ((p, "parents", "tab:blue"), (g, label, "tab:orange")):
            if len(x) == 0:
                continue
            # one filled step outline per histogram: bars would be hundreds of patches per figure
            ax.hist(x, bins=edges, density=True, histtype="stepfilled", alpha=0.35, color=colour, label=f"{name} (n={len(x)})")
            if len(x) > 2 and np.std(x) > 0:
                ax.plot(grid, stats.gaussian_kde(x)(grid), color=colour, lw=1.8)
        unit = f" ({units}{_POWER[key]})" if units and key in _POWER else ""
        ax.set_xlabel(_LABELS.get(key, key) + unit)
        ax.set_ylabel("probability density")
    for ax in list(axes.flat)[len(features):]:
        ax.axis("off")
    axes.flat[0].legend(frameon=False, fontsize=8)
    fig.suptitle(f"feature distributions: parents vs {label}")
    fig.tight_layout()
    try:
        return _save(fig, Path(stem), formats)
    finally:
        plt.close(fig)
