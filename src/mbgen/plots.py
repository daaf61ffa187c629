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
    return _save(fig, path)


def prior_kl(table, path) -> Path:
    """KL to N(0, 1) per latent dimension: mean per-grain KL (encoder) and KL of the fitted aggregate."""
    fig, ax = plt.subplots(figsize=(max(6.0, 0.06 * len(table) + 4), 3.5))
    dim = table["dim"].to_numpy()
    ax.bar(dim, table["kl_grain"].to_numpy(), width=0.8, color="tab:blue", alpha=0.6,
           label="mean per-grain KL(q(z|x) ‖ N(0,1))")
    lo, mid, hi = (table[c].to_numpy() for c in ("kl_agg_lo", "kl_agg", "kl_agg_hi"))
    ax.errorbar(dim, mid, yerr=[mid - lo, hi - mid], fmt="o", ms=2, lw=0.8, color="tab:red",
                label="KL(q_agg ‖ N(0,1)), posterior interval")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_xlabel("latent dimension")
    ax.set_ylabel("KL (nats)")
    ax.legend(fontsize=7)
    return _save(fig, path)
