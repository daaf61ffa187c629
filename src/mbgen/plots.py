"""Every figure of mbgen (matplotlib, headless Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mbgen.metaball import _atomic_write  # noqa: E402


def _save(fig, path: Path) -> Path:
    path = Path(path)
    _atomic_write(path, lambda t: fig.savefig(t, dpi=120, bbox_inches="tight", format=path.suffix.lstrip(".") or "png"))
    plt.close(fig)
    return path


# --- VAE training and generation (issue 6) -------------------------------------------------------


def plot_training_history(history: dict, path: Path, *, annealer: bool = True) -> Path:
    """The paper's Fig. 3: reconstruction and distribution (KL) terms per step, with β."""
    step = np.asarray(history["step"])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(step, history["recon"], lw=0.8, label="reconstruction item")
    ax.plot(step, history["kl"], lw=0.8, label="distribution item (KL)")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss term")
    ax2 = ax.twinx()
    ax2.plot(step, history["beta"], color="k", ls="--", lw=1, label="β")
    ax2.set_ylim(0, 1.05)
    ax2.set_ylabel("β")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper right")
    ax.set_title("training with the distribution annealer" if annealer else "training without annealer (β = 1)")
    return _save(fig, path)


def plot_mesh_strip(meshes, path: Path, *, labels=None, title: str | None = None) -> Path:
    """Shaded meshes in a row, one per panel, same scale (the paper's Figs. 4–6).

    meshes : sequence of trimesh.Trimesh or None (None draws an empty, labelled panel).
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    meshes = list(meshes)
    labels = list(labels) if labels is not None else [""] * len(meshes)
    fig = plt.figure(figsize=(2.2 * max(len(meshes), 1), 2.6))
    ok = [m for m in meshes if m is not None]
    half = max((float(np.ptp(m.vertices - m.centroid, axis=0).max()) for m in ok), default=1.0) / 2 * 1.05
    light = np.array([0.4, 0.3, 0.85])
    light /= np.linalg.norm(light)
    for i, (m, lab) in enumerate(zip(meshes, labels)):
        ax = fig.add_subplot(1, len(meshes), i + 1, projection="3d")
        ax.set_axis_off()
        if m is not None:
            v = m.vertices - m.centroid
            shade = 0.35 + 0.65 * np.clip(m.face_normals @ light, 0, 1)
            colors = np.outer(shade, [0.80, 0.62, 0.42])
            ax.add_collection3d(Poly3DCollection(v[m.faces], facecolors=colors, edgecolor="none"))
        else:
            lab = f"{lab}\n(rejected)"
        for set_lim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
            set_lim(-half, half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_title(str(lab), fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)
