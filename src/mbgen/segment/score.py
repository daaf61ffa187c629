"""Scores of a segmentation against true labels: recovery at an IoU, fragments, under- and over-segmentation."""

from __future__ import annotations

import numpy as np

__all__ = ["overlaps", "segmentation_scores"]


def overlaps(truth: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Voxels shared by each true and predicted label.

    Returns
    -------
    ndarray of int64, shape (truth.max() + 1, pred.max() + 1)
        Row 0 / column 0 count voxels against background.
    """
    if truth.shape != pred.shape:
        raise ValueError(f"label volumes differ in shape: {truth.shape} vs {pred.shape}")
    nt, npred = int(truth.max()), int(pred.max())
    t, p = truth.ravel().astype(np.int64), pred.ravel().astype(np.int64)
    return np.bincount(t * (npred + 1) + p, minlength=(nt + 1) * (npred + 1)).reshape(nt + 1, npred + 1)


def segmentation_scores(truth: np.ndarray, pred: np.ndarray, *, iou: float = 0.9, part: float = 0.1,
                        inside: float = 0.8) -> dict[str, float]:
    """How well `pred` recovers the grains of `truth`.

    Parameters
    ----------
    truth, pred : ndarray of int, same shape
        Label volumes, 0 = background.
    iou : float
        A true grain is recovered when some predicted grain matches it at this IoU or more.
    part : float
        A share of a grain that counts as a piece of it (for over- and under-segmentation).
    inside : float
        A kept grain is a fragment when it matches no true grain at `iou` yet at least this share
        of it lies inside one true grain (a piece of one grain).

    Returns
    -------
    dict with true, kept, recovered (share of true grains), fragments (share of kept grains),
    over (true grains split into ≥ 2 kept pieces of ≥ `part` of the grain each), under (kept grains
    holding ≥ 2 true grains at ≥ `part` of the kept grain each), median_iou.
    """
    m = overlaps(truth, pred)
    size_t, size_p = m.sum(axis=1), m.sum(axis=0)
    inter = m[1:, 1:].astype(float)
    union = size_t[1:, None] + size_p[None, 1:] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        j = np.where(union > 0, inter / union, 0.0)
        of_true = inter / np.maximum(size_t[1:, None], 1)
        of_pred = inter / np.maximum(size_p[None, 1:], 1)
    nt, npred = j.shape
    best_t = j.max(axis=1) if npred else np.zeros(nt)
    best_p = j.max(axis=0) if nt else np.zeros(npred)
    piece = (best_p < iou) & ((of_pred.max(axis=0) if nt else np.zeros(npred)) >= inside)
    return {
        "true": float(nt),
        "kept": float(npred),
        "recovered": float((best_t >= iou).mean()) if nt else float("nan"),
        "fragments": float(piece.mean()) if npred else 0.0,
        "over": float(((of_true >= part).sum(axis=1) >= 2).sum()),
        "under": float(((of_pred >= part).sum(axis=0) >= 2).sum()),
        "median_iou": float(np.median(best_t)) if nt else float("nan"),
    }
