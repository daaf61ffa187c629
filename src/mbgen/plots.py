"""Every figure mbgen draws: matplotlib on the Agg backend, headless, written atomically.

Each area keeps its functions together under its own header.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # headless: no display on servers and CI

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mbgen.features import FEATURES, PLOTTED, feature_label
from mbgen.io.files import atomic_write


def _save(fig, path: str | os.PathLike, dpi: int = 120, *, tight: bool = False, close: bool = True) -> Path:
    """Save `fig` atomically (format from the suffix, PNG by default) and close it.

    Without `tight` a PNG is exactly figsize × dpi pixels (what the picture tests check);
    `tight` trims the margins for figures whose size matters less than their content.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, format=fmt, dpi=dpi, bbox_inches="tight" if tight else None))
    finally:
        if close:
            plt.close(fig)
    return path


# --- galleries and meshes (export/pictures) -------------------------------------------------

# light from the upper left front, as in the paper's renderings
_LIGHT = np.array([-0.4, -0.5, 0.75]) / np.linalg.norm([-0.4, -0.5, 0.75])
PARENT_COLOUR = (0.80, 0.62, 0.42)
CLONE_COLOUR = (0.45, 0.62, 0.80)


def draw_mesh(ax, mesh, *, colour=PARENT_COLOUR, ambient: float = 0.3, half: float | None = None) -> None:
    """Draw a triangle mesh on a 3-D axis with Lambert shading, equal axes and no frame.

    Parameters
    ----------
    ax : mpl_toolkits.mplot3d.axes3d.Axes3D
    mesh : trimesh.Trimesh
    colour : RGB tuple in [0, 1]
    ambient : float
        Brightness of faces turned away from the light.
    half : float, optional
        Half-width of the view box; give one value to several panels to draw them at one scale.
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tris = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    lambert = np.clip(np.asarray(mesh.face_normals) @ _LIGHT, 0.0, 1.0)
    shade = ambient + (1.0 - ambient) * lambert
    faces = np.clip(np.outer(shade, colour), 0.0, 1.0)
    # edges in the face colour close the hairline gaps antialiasing leaves between faces
    ax.add_collection3d(Poly3DCollection(tris, facecolors=faces, edgecolors=faces, linewidths=0.2))
    lo, hi = mesh.bounds
    centre = 0.5 * (lo + hi)
    half = 0.5 * float((hi - lo).max()) if half is None else half
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=25, azim=-60)
    ax.set_axis_off()


def mesh_strip(
    meshes: Sequence,
    labels: Sequence[str],
    path: str | os.PathLike,
    *,
    colour=CLONE_COLOUR,
    panel: float = 2.0,
    dpi: int = 100,
    title: str | None = None,
    same_scale: bool = True,
) -> Path:
    """One row of shaded meshes with a label under each (latent-arithmetic strips, paper Figs. 4–6).

    Parameters
    ----------
    meshes : sequence of trimesh.Trimesh or None
        None draws an empty panel marked "(rejected)".
    labels : sequence of str, same length
    path : path of the PNG to write
    colour : RGB tuple
    panel : float
        Width and height of one panel in inches.
    dpi : int

    Returns
    -------
    Path
        The PNG, ``round(len(meshes) · panel · dpi)`` pixels wide and ``round(panel · dpi)`` high.
    """
    if len(meshes) == 0:
        raise ValueError(f"{path}: no meshes to draw")
    if len(labels) != len(meshes):
        raise ValueError(f"{path}: {len(labels)} labels for {len(meshes)} meshes")
    drawn = [m for m in meshes if m is not None]
    # one scale for the whole strip, so that size changes along it show
    half = max((0.5 * float(np.ptp(m.bounds, axis=0).max()) for m in drawn), default=1.0) if same_scale else None
    fig = plt.figure(figsize=(panel * len(meshes), panel))
    for j, (mesh, label) in enumerate(zip(meshes, labels)):
        ax = fig.add_subplot(1, len(meshes), j + 1, projection="3d")
        if mesh is None:
            ax.set_axis_off()
            label = f"{label}\n(rejected)"
        else:
            draw_mesh(ax, mesh, colour=colour, half=half)
        ax.set_title(str(label), y=-0.08, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0, right=1, bottom=0.05, top=0.92 if title else 1.0, wspace=0)
    return _save(fig, path, dpi)


def gallery(
    parents: Sequence,
    clones: Sequence,
    path: str | os.PathLike,
    *,
    parent_labels: Sequence[str] | None = None,
    clone_labels: Sequence[str] | None = None,
    panel: float = 2.0,
    dpi: int = 100,
) -> Path:
    """Parents (top row) and clones (bottom row) as shaded meshes, like the paper's Figs. 11–12.

    Parameters
    ----------
    parents, clones : sequences of trimesh.Trimesh
        Drawn in columns; the figure is as wide as the longer row.
    path : path of the PNG to write
    parent_labels, clone_labels : sequences of str, optional
    panel : float
        Inches per panel.
    dpi : int

    Returns
    -------
    Path
        The PNG, ``round(max(len) · panel · dpi)`` × ``round(2 · panel · dpi)`` pixels.
    """
    cols = max(len(parents), len(clones))
    if cols == 0:
        raise ValueError(f"{path}: no parents and no clones to draw")
    fig = plt.figure(figsize=(panel * cols, 2 * panel))
    rows = [
        (parents, parent_labels, PARENT_COLOUR, "parents"),
        (clones, clone_labels, CLONE_COLOUR, "clones"),
    ]
    for r, (meshes, labels, colour, word) in enumerate(rows):
        for j, mesh in enumerate(meshes):
            ax = fig.add_subplot(2, cols, r * cols + j + 1, projection="3d")
            draw_mesh(ax, mesh, colour=colour)
            if labels is not None:
                ax.set_title(str(labels[j]), y=-0.05, fontsize=8)
        fig.text(0.005, 0.75 - 0.5 * r, word, rotation=90, va="center", fontsize=10)
    fig.subplots_adjust(left=0.02, right=1, bottom=0.02, top=1, wspace=0, hspace=0.05)
    return _save(fig, path, dpi)


def loss_curves(
    history, path: str | os.PathLike, *, width: float = 7.0, height: float = 4.0, dpi: int = 100, title: str | None = None
) -> Path:
    """Training curves: reconstruction and KL terms (log scale) and the annealer's β.

    Parameters
    ----------
    history : mapping of column -> sequence, a pandas DataFrame, or a sequence of row mappings
        Columns ``step``, ``recon``, ``kl``, ``beta`` (paper Eq. 2's two terms and the weight).
    path : path of the PNG to write
    width, height : float
        Inches.
    dpi : int

    Returns
    -------
    Path
        The PNG, ``round(width · dpi)`` × ``round(height · dpi)`` pixels.
    """
    cols = _columns(history, ("step", "recon", "kl", "beta"), path)
    fig, ax = plt.subplots(figsize=(width, height))
    ax.plot(cols["step"], cols["recon"], label="reconstruction", color="tab:blue")
    ax.plot(cols["step"], cols["kl"], label="KL", color="tab:red")
    if np.all(cols["recon"] > 0) and np.all(cols["kl"] > 0):
        ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss term")
    twin = ax.twinx()
    twin.plot(cols["step"], cols["beta"], label="β", color="0.4", linestyle="--")
    twin.set_ylabel("β")
    twin.set_ylim(-0.05, max(1.05, float(np.max(cols["beta"])) * 1.05))
    lines = ax.get_lines() + twin.get_lines()
    ax.legend(lines, [ln.get_label() for ln in lines], loc="upper right")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path, dpi)


def _columns(history, names, path) -> dict[str, np.ndarray]:
    """Columns of a history given as a mapping, a DataFrame or a list of rows, checked."""
    if isinstance(history, Mapping) or hasattr(history, "columns"):
        missing = [n for n in names if n not in history]
        get = lambda n: history[n]  # noqa: E731
    else:
        rows = list(history)
        missing = [n for n in names if not rows or n not in rows[0]]
        get = lambda n: [row[n] for row in rows]  # noqa: E731
    if missing:
        raise ValueError(f"{path}: history lacks columns {missing} (need {list(names)})")
    cols = {n: np.asarray(get(n), dtype=float) for n in names}
    if len({len(v) for v in cols.values()}) != 1 or len(cols[names[0]]) == 0:
        raise ValueError(f"{path}: history columns are empty or of different lengths")
    return cols


def make_gallery(
    run_dir: str | os.PathLike,
    *,
    count: int = 8,
    resolution: int = 32,
    panel: float = 2.0,
    dpi: int = 100,
) -> Path:
    """Write ``run_dir/gallery.png``: the first `count` parents over the first `count` clones.

    Reads ``serialize/avatars.npz`` and ``generate/clones.npz`` (both must have finished); meshes
    are drawn in physical units about each grain's centroid at `resolution`
    (``export.gallery.count`` / ``export.gallery.resolution`` in the config).

    Returns
    -------
    Path
        ``run_dir/gallery.png``.
    """
    from mbgen.io.export import avatar_metaball, surface_mesh
    from mbgen.metaball import AvatarSet
    from mbgen.pipeline import StageContext

    run_dir = Path(run_dir)
    if count < 1:
        raise ValueError(f"gallery count must be >= 1, got {count}")
    ctx = StageContext(run_dir=run_dir, stage="gallery")
    rows = []
    for stage, name in (("serialize", "avatars.npz"), ("generate", "clones.npz")):
        avatars = AvatarSet.load(ctx.artefact(stage, name))
        idx = range(min(count, len(avatars)))
        meshes = [surface_mesh(avatar_metaball(avatars, i), resolution=resolution, name=avatars.names[i]) for i in idx]
        rows.append((meshes, [avatars.names[i] for i in idx]))
    (parents, plabels), (clones, clabels) = rows
    return gallery(parents, clones, run_dir / "gallery.png", parent_labels=plabels, clone_labels=clabels, panel=panel, dpi=dpi)


# ----------------------------------------------------------------------------------------------
# prior check (mbgen.prior)
# ----------------------------------------------------------------------------------------------
def prior_intervals(table, path, *, interval_mass: float = 0.95) -> Path:
    """Per-dimension posterior intervals of the aggregate loc (against 0) and scale (against 1).

    Parameters
    ----------
    table : pandas.DataFrame
        `PriorCheck.table` (dim, loc_mean/lo/hi, scale_mean/lo/hi, loc_outside, scale_outside, active).
    path : path of the PNG to write
    """
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 0.06 * len(table) + 4), 6), sharex=True)
    dim = table["dim"].to_numpy()
    for ax, key, target in ((axes[0], "loc", 0.0), (axes[1], "scale", 1.0)):
        mean, lo, hi = (table[f"{key}_{s}"].to_numpy() for s in ("mean", "lo", "hi"))
        # a chain stuck on one value has a float32 mean an ulp outside its own quantiles, and
        # matplotlib refuses negative error bars
        lo, hi = np.minimum(lo, mean), np.maximum(hi, mean)
        bad = table[f"{key}_outside"].to_numpy(bool)
        for sel, colour, label in ((~bad, "tab:blue", f"{target:g} inside"), (bad, "tab:red", f"{target:g} outside")):
            if sel.any():
                ax.errorbar(dim[sel], mean[sel], yerr=[mean[sel] - lo[sel], hi[sel] - mean[sel]], fmt="o", ms=2,
                            lw=0.8, color=colour, label=label)
        ax.axhline(target, color="k", lw=0.8, ls="--")
        ax.set_ylabel(f"aggregate {key}")
    inactive = ~table["active"].to_numpy(bool)
    if inactive.any():
        axes[1].scatter(dim[inactive], np.full(inactive.sum(), axes[1].get_ylim()[0]), marker="|", color="grey",
                        label="inactive unit")
    for ax in axes:
        ax.legend(loc="upper right", fontsize=7)
    axes[0].set_title(f"prior check: {100 * interval_mass:g} % posterior intervals per latent dimension")
    axes[1].set_xlabel("latent dimension")
    return _save(fig, path, tight=True)


def prior_kl(table, path) -> Path:
    """KL to N(0, 1) per latent dimension: mean per-grain KL (encoder) and KL of the fitted aggregate."""
    fig, ax = plt.subplots(figsize=(max(6.0, 0.06 * len(table) + 4), 3.5))
    dim = table["dim"].to_numpy()
    ax.bar(dim, table["kl_grain"].to_numpy(), width=0.8, color="tab:blue", alpha=0.6,
           label="mean per-grain KL(q(z|x) ‖ N(0,1))")
    lo, mid, hi = (table[c].to_numpy() for c in ("kl_agg_lo", "kl_agg", "kl_agg_hi"))
    # the point is the posterior mean of a skewed quantity: it may lie outside the quantile
    # interval (few draws), which errorbar's yerr cannot show
    ax.vlines(dim, lo, hi, lw=0.8, color="tab:red", label="KL(q_agg ‖ N(0,1)), posterior interval")
    ax.plot(dim, mid, "o", ms=2, color="tab:red", label="KL(q_agg ‖ N(0,1)), posterior mean")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_xlabel("latent dimension")
    ax.set_ylabel("KL (nats)")
    ax.legend(fontsize=7)
    return _save(fig, path, tight=True)


# ---------------------------------------------------------------------------------------------
# evaluate: parents vs clones feature distributions (paper Figs. 13-16)
# ---------------------------------------------------------------------------------------------

# the paper's six panels, then the features it folds into D_ns (D_n, D_s): a clone population can
# match D_ns while both diameters are off
DENSITIES: tuple[str, ...] = PLOTTED + tuple(k for k in FEATURES if k not in PLOTTED)


def feature_densities(
    parents,
    generated,
    stem,
    *,
    features: Sequence[str] = DENSITIES,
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
        Panels, in order (default `DENSITIES`: the paper's, `mbgen.features.PLOTTED`, then D_n and D_s).
    label : str
        Legend name of the generated population.
    units : str
        Length unit, for the axis labels of A, V, D_n, D_s.
    bins : int
        Histogram bins over the common range of both populations.
    formats : sequence of str
        Matplotlib output formats; none: no figure is drawn.

    Returns
    -------
    list of Path
        The written files.
    """
    from scipy import stats

    if not formats:  # drawing a figure costs seconds; nothing asked, nothing drawn
        return []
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
        ax.set_xlabel(feature_label(key, units))
        ax.set_ylabel("probability density")
    for ax in list(axes.flat)[len(features):]:
        ax.axis("off")
    axes.flat[0].legend(frameon=False, fontsize=8)
    fig.suptitle(f"feature distributions: parents vs {label}")
    fig.tight_layout()
    try:
        return [_save(fig, Path(f"{stem}.{fmt}"), 150, close=False) for fmt in formats]
    finally:
        plt.close(fig)


def density_figures(jobs) -> list[Path]:
    """`feature_densities(parents, generated, stem, **keywords)` for each (parents, generated, stem,
    keywords) of `jobs`, in order: the files of all (one call, for a spawned process to draw several)."""
    return [path for parents, generated, stem, kw in jobs for path in feature_densities(parents, generated, stem, **kw)]
