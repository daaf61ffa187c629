"""Parents vs clones: distribution comparison, novelty (copy detection), baselines
(the stage is mbgen.stages.evaluate).

Per shape feature (SPEC §5, paper Appendix B) two populations are compared by

* ``mean_err`` = |mean_g − mean_p| / |mean_p| and ``std_err`` = |std_g − std_p| / std_p, the
  relative errors of the paper's Appendix B (std with ddof = 1);
* ``ks``, the two-sample Kolmogorov–Smirnov statistic (and its p-value ``ks_p``);
* ``w1``, the Wasserstein-1 distance between the two samples divided by std_p, so it reads as
  "how many parent standard deviations the distributions are apart".

Matching distributions is not enough: returning the parents themselves would match perfectly.
`novelty` compares each generated avatar's distance to its nearest parent with the parents'
leave-one-out nearest-neighbour distances, in standardised feature space and in descriptor space
(a permutation- and rotation-invariant Chamfer distance between control-point sets), and flags
copying. Two baselines are evaluated the same way: a Gaussian (PCA) model of the flattened
descriptors, and resampling the parents with jitter.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from mbgen.features import FEATURES, feature_unit
from mbgen.metaball import PRINCIPAL_FLIPS, AvatarSet, centers_in_principal_frame, reach, scale_avatars

__all__ = [
    "STATISTICS",
    "compare_populations",
    "comparison_markdown",
    "descriptor_distances",
    "gaussian_baseline",
    "jitter_baseline",
    "nearest_descriptors",
    "novelty",
    "nearest_shapes",
]

STATISTICS: tuple[str, ...] = ("mean_err", "std_err", "ks", "w1")


def _column(df: pd.DataFrame, key: str, where: str) -> np.ndarray:
    if key not in df:
        raise ValueError(f"{where}: no column '{key}' (columns: {list(df.columns)})")
    x = pd.to_numeric(df[key], errors="coerce").to_numpy(dtype=float)
    return x[np.isfinite(x)]


def compare_populations(
    parents: pd.DataFrame, generated: pd.DataFrame, features: Sequence[str] = FEATURES
) -> pd.DataFrame:
    """Per-feature distribution comparison of a generated population against the parents.

    Parameters
    ----------
    parents, generated : pandas.DataFrame
        Feature tables (e.g. from `shape_features_many`), one row per particle. NaN rows (particles
        that could not be measured) are left out per feature.
    features : sequence of str
        Columns to compare.

    Returns
    -------
    pandas.DataFrame
        Index `features`; columns ``parent_mean``, ``parent_std``, ``mean``, ``std``, ``n_parents``,
        ``n``, ``mean_err``, ``std_err``, ``ks``, ``ks_p``, ``w1`` (see the module docstring).

    Raises
    ------
    ValueError
        If either population has fewer than 2 finite values of a feature.

    References
    ----------
    Paper Appendix B (relative errors of means and standard deviations).
    """
    from scipy import stats

    rows = {}
    for key in features:
        p = _column(parents, key, "parents")
        g = _column(generated, key, "generated")
        for name, x in (("parents", p), ("generated", g)):
            if len(x) < 2:
                raise ValueError(f"{name}: feature '{key}' has {len(x)} finite values; need at least 2 to compare")
        mp, sp, mg, sg = p.mean(), p.std(ddof=1), g.mean(), g.std(ddof=1)
        ks = stats.ks_2samp(p, g)
        with np.errstate(divide="ignore", invalid="ignore"):
            rows[key] = {
                "parent_mean": mp,
                "parent_std": sp,
                "mean": mg,
                "std": sg,
                "n_parents": len(p),
                "n": len(g),
                "mean_err": abs(mg - mp) / abs(mp) if mp != 0 else (0.0 if mg == mp else math.inf),
                "std_err": abs(sg - sp) / sp if sp > 0 else (0.0 if sg == 0 else math.inf),
                "ks": float(ks.statistic),
                "ks_p": float(ks.pvalue),
                "w1": stats.wasserstein_distance(p, g) / sp if sp > 0 else math.nan,
            }
    return pd.DataFrame.from_dict(rows, orient="index").rename_axis("feature")


# --- descriptors ------------------------------------------------------------------------------




def _point_sets(avatars: AvatarSet, canonical: bool) -> tuple[np.ndarray, np.ndarray]:
    """Control points as (x, y, z, sqrt(k)) (all lengths), shape (N, n, 4), and their mask (k > 0).

    With `canonical`, each set is put in its own principal frame (`centers_in_principal_frame`),
    so a rotated copy lands on its original up to one of the `PRINCIPAL_FLIPS`.
    """
    k, c = avatars.k.astype(float), avatars.centers.astype(float)
    mask = k > 0
    if canonical:
        c = centers_in_principal_frame(k, c)
    pts = np.concatenate([c, np.sqrt(np.maximum(k, 0.0))[..., None]], axis=-1)
    return pts, mask


def _chamfer_one(ai: np.ndarray, pb: np.ndarray, wb: np.ndarray, flips: np.ndarray) -> np.ndarray:
    """Chamfer distance of one active point set ai (m, 4) to each padded set pb (K, n, 4), shape (K,).

    Inactive points of pb sit far away (never a nearest point) and have weight 0 in wb (K, n).
    `_chamfer_many` with one row.
    """
    return _chamfer_many(ai[None], pb[None], wb[None], flips)[0]


def _chamfer_many(ai: np.ndarray, pb: np.ndarray, wb: np.ndarray, flips: np.ndarray) -> np.ndarray:
    """`_chamfer_one` for G rows at once: active point sets ai (G, m, 4) of as many points each,
    against their own padded sets pb (G, K, n, 4) with weights wb (G, K, n); shape (G, K).

    Every reduction runs along a trailing axis of a contiguous array, so a row's distances are the
    same bits whether it comes alone or stacked with others (tests/test_compare.py).
    """
    # the rotated variants of each a_i, (G, flips, m, 4); sqrt(k) does not rotate
    var = np.concatenate([ai[:, None, :, :3] * flips[None, :, None, :],
                          np.broadcast_to(ai[:, None, :, 3:], (len(ai), len(flips), ai.shape[1], 1))], axis=-1)
    d = np.sqrt(np.sum((var[:, :, None, :, None, :] - pb[:, None, :, None, :, :]) ** 2, axis=-1))  # (G, flips, K, m, n)
    a_to_b = d.min(axis=4).mean(axis=3)
    b_to_a = np.sum(d.min(axis=3) * wb[:, None], axis=3)
    return (0.5 * (a_to_b + b_to_a)).min(axis=1)


def _padded(avatars: AvatarSet, canonical: bool):
    pts, mask = _point_sets(avatars, canonical)
    span = float(np.abs(pts[mask]).max()) if mask.any() else 1.0
    # inactive points far away: never anyone's nearest point, so no masks in the big arrays
    pts = np.where(mask[..., None], pts, 1e3 * (span + 1.0))
    weights = mask / np.maximum(mask.sum(axis=1), 1)[:, None]
    return pts, mask, weights


def descriptor_distances(a: AvatarSet, b: AvatarSet, *, canonical: bool = True, exclude_self: bool = False) -> np.ndarray:
    """Symmetric Chamfer distance between the control-point sets of every pair, shape (len(a), len(b)).

    d(A, B) = ½ (mean_{p∈A} min_{q∈B} |p − q| + mean_{q∈B} min_{p∈A} |p − q|) over the active
    control points (k > 0) as (x, y, z, √k), in the avatars' length unit. It ignores the order of
    the control points (which does not change the solid); with `canonical` it also ignores
    rotations (minimum over the principal-axis sign flips). `exclude_self` sets the diagonal to
    inf (for a set against itself). For the nearest set only, `nearest_descriptors` is faster.
    """
    pa, ma, _ = _padded(a, canonical)
    pb, mb, wb = _padded(b, canonical)
    flips = PRINCIPAL_FLIPS if canonical else PRINCIPAL_FLIPS[:1]
    out = np.full((len(pa), len(pb)), np.inf)
    has_b = mb.any(axis=1)
    for i in range(len(pa)):
        if ma[i].any():
            out[i, has_b] = _chamfer_one(pa[i][ma[i]], pb[has_b], wb[has_b], flips)
    if exclude_self:
        np.fill_diagonal(out, np.inf)
    return out


# A bound on |_chamfer_fast - _chamfer_one| over R_a + R_b, the largest |(x, y, z, sqrt k)| of the
# two sets' active points (|v|, |q| below). With u = 2^-24 (float32): the casts move each point by
# <= u |v|, so a distance by <= u (|v| + |q|); the float32 |v|^2 + |q|^2 - 2 v.q (a 4-term BLAS dot,
# two 4-term squared norms, two adds) is off |v - q|^2 by <= ~10 u (|v| + |q|)^2 (the dot's error
# <= 4u |v||q| by Cauchy-Schwarz); the clamp at 0 only lowers that, and |sqrt x' - sqrt x| <=
# sqrt|x' - x|, so each point distance is off by <= sqrt(10 u) (|v| + |q|) ~ 7.7e-4 (R_a + R_b);
# the mins, the weighted means (float32 sums of <= 40 terms: relative 40 u more), the average of
# the two directions and the min over flips keep that bound. Taken 5x wider here.
_RANK_ERROR = 4e-3


def _chamfer_fast(var: np.ndarray, wa: np.ndarray, pb: np.ndarray, qb: np.ndarray, wb: np.ndarray) -> np.ndarray:
    """`_chamfer_one` for many sets at once, in float32 by |p|² + |q|² − 2 p·q (one BLAS product),
    for ranking only: shape (A, K).

    var (A, flips, n, 4): the rotated variants of A padded sets (inactive points far away, weight
    0 in wa (A, n), which holds 1 / m for the m active ones); pb (K, n, 4), qb = |pb|² (K, n) and
    wb (K, n) in float32. The rounding of the expansion (~3e-4 of the grain size) is far below the
    distances between different grains.
    """
    d2 = np.einsum("afmc,bnc->afbmn", var, pb, optimize=True)
    d2 *= -2.0
    d2 += np.sum(var * var, axis=-1)[:, :, None, :, None]
    d2 += qb[None, None, :, None, :]
    np.maximum(d2, 0.0, out=d2)
    a_to_b = np.sum(np.sqrt(d2.min(axis=4)) * wa[:, None, None, :], axis=3)
    b_to_a = np.sum(np.sqrt(d2.min(axis=3)) * wb[None, None], axis=3)
    return (0.5 * (a_to_b + b_to_a)).min(axis=1)


def nearest_descriptors(
    a: AvatarSet, b: AvatarSet, *, canonical: bool = True, exclude_self: bool = False, refine: int = 4, chunk: int = 512
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest set of `b` to each set of `a` by `descriptor_distances`: (index (len(a),), distance (len(a),)).

    Every pair is ranked with a float32 Chamfer distance (`_chamfer_fast`, ~4x cheaper than the
    exact one); the `refine` best of each row are the candidates, and the nearest of them by the
    exact float64 distance is returned. Candidates that the ranking's error bound (`_RANK_ERROR`)
    puts beyond the best-ranked one's exact distance are not computed: they cannot be it.
    """
    pa, ma, wa = _padded(a, canonical)
    pb, mb, wb = _padded(b, canonical)
    flips = PRINCIPAL_FLIPS if canonical else PRINCIPAL_FLIPS[:1]
    pb32 = pb.astype(np.float32)
    qb = np.sum(pb32 * pb32, axis=-1)
    wb32 = wb.astype(np.float32)
    dead = ~mb.any(axis=1)
    # the rotated variants of every padded set of a (sqrt(k) does not rotate), ranked against b
    # many rows per BLAS product: one product per row of a (1,400 rows in the default run's
    # novelty, each against 24 parents) spent most of its time in einsum's per-call overhead
    var = np.concatenate([pa[:, None, :, :3] * flips[None, :, None, :],
                          np.broadcast_to(pa[:, None, :, 3:], (len(pa), len(flips), pa.shape[1], 1))], axis=-1)
    var = var.astype(np.float32)
    wa32 = wa.astype(np.float32)
    cols = min(len(pb), chunk)
    rows = max(1, 4_000_000 // (len(flips) * pa.shape[1] * pb.shape[1] * cols))  # ~16 MB of d2 a product
    approx_all = np.empty((len(pa), len(pb)))
    for r in range(0, len(pa), rows):
        for s in range(0, len(pb), chunk):
            approx_all[r : r + rows, s : s + chunk] = _chamfer_fast(
                var[r : r + rows], wa32[r : r + rows], pb32[s : s + chunk], qb[s : s + chunk], wb32[s : s + chunk])
    idx, dist = np.zeros(len(pa), dtype=np.int64), np.full(len(pa), np.inf)
    # |approx - exact| <= _RANK_ERROR (R_a + R_b) for every pair (see _RANK_ERROR), R the largest
    # |(x, y, z, sqrt k)| of a set's active points
    ra = np.array([np.linalg.norm(pa[i][ma[i]], axis=-1).max() if ma[i].any() else 0.0 for i in range(len(pa))])
    rb = np.array([np.linalg.norm(pb[j][mb[j]], axis=-1).max() if mb[j].any() else 0.0 for j in range(len(pb))])
    cands, first = {}, {}
    for i in range(len(pa)):
        m = int(ma[i].sum())
        if m == 0:
            continue
        approx = approx_all[i]
        approx[dead] = np.inf
        if exclude_self:
            approx[i] = np.inf
        r = min(refine, len(approx))
        cand = np.argpartition(approx, r - 1)[:r]
        cand = cand[np.isfinite(approx[cand])]
        if len(cand) == 0:
            continue
        cands[i] = cand
        first.setdefault((m, 1), []).append((i, [int(cand[approx[cand].argmin()])]))
    # the exact distance of each row's best-ranked candidate first; a candidate whose ranked distance
    # less the ranking's error bound still exceeds it cannot be the nearest (nor tie it), so only the
    # others get their exact distance: on the default run's clones at most ~1.6 (descriptors) and
    # ~1.3 (shapes) of the 4 candidates a row. The nearest among those left, first in `cand`
    # order, is the one the exact distances of all `refine` candidates give, with the same bits.
    best = _exact_rows(first, pa, ma, pb, wb, flips)
    second = {}
    for i, cand in cands.items():
        j0, d0 = next(iter(best[i].items()))
        more = [int(j) for j in cand if j != j0 and approx_all[i, j] - _RANK_ERROR * (ra[i] + rb[j]) <= d0]
        if more:
            second.setdefault((int(ma[i].sum()), len(more)), []).append((i, more))
    rest = _exact_rows(second, pa, ma, pb, wb, flips)
    for i, cand in cands.items():
        exact = {**best[i], **rest.get(i, {})}
        keep = [int(j) for j in cand if int(j) in exact]
        d = np.array([exact[j] for j in keep])
        idx[i], dist[i] = keep[int(d.argmin())], d.min()
    return idx, dist


def _exact_rows(groups, pa, ma, pb, wb, flips) -> dict:
    """Exact distances {row: {candidate: distance}} of `groups` {(active points, count): [(row,
    candidates)]}: rows of as many active points and candidates stack into one array and go through
    `_chamfer_one`'s operations in its order along the same trailing axes (`_chamfer_many`), so each
    distance is bit for bit the one `_chamfer_one` gives (tests/test_compare.py); one call per row
    cost most of the default run's novelty."""
    out = {}
    for (m, r), rows in groups.items():
        step = max(1, 2_000_000 // (len(flips) * r * m * pb.shape[1]))
        for s in range(0, len(rows), step):
            part = rows[s : s + step]
            cand = np.array([c for _, c in part])  # (G, r)
            ai = np.stack([pa[i][ma[i]] for i, _ in part])  # (G, m, 4)
            d = _chamfer_many(ai, pb[cand], wb[cand], flips)  # (G, r)
            for g, (i, c) in enumerate(part):
                out[i] = dict(zip(c, d[g].tolist()))
    return out


def nearest_shapes(generated: AvatarSet, parents: AvatarSet, *, canonical: bool = True) -> tuple[np.ndarray, float]:
    """Shape distance of each generated avatar to its nearest parent, and the parents' median
    distance to their nearest other parent: `nearest_descriptors` with every avatar at unit reach.

    Returns (distances of shape (len(generated),), median); a generated avatar nearer than a
    fraction (`copy_factor`) of the median is a copy of that parent's shape.
    """
    pu = _unit_reach(parents)
    ref = nearest_descriptors(pu, pu, canonical=canonical, exclude_self=True)[1]
    dist = nearest_descriptors(_unit_reach(generated), pu, canonical=canonical)[1]
    return dist, float(np.median(ref[np.isfinite(ref)]))


def _unit_reach(avatars: AvatarSet) -> AvatarSet:
    """The avatars at physical size divided by their reaches (`mbgen.metaball.reach`)."""
    p = avatars.physical()
    d = scale_avatars(np.concatenate([p.k[..., None], p.centers], axis=-1), 1.0 / reach(p.k))
    return AvatarSet.from_descriptors(d, names=p.names, units=p.units)


def _standardised(df: pd.DataFrame, ref: pd.DataFrame, features: Sequence[str]) -> np.ndarray:
    x = df[list(features)].to_numpy(dtype=float)
    r = ref[list(features)].to_numpy(dtype=float)
    mu, sd = np.nanmean(r, axis=0), np.nanstd(r, axis=0, ddof=1)
    sd = np.where(sd > 0, sd, 1.0)
    return (x - mu) / sd


def novelty(
    parent_features: pd.DataFrame,
    features: pd.DataFrame,
    parents: AvatarSet,
    generated: AvatarSet,
    *,
    canonical: bool = True,
    copy_factor: float = 0.25,
    max_copy_rate: float = 0.05,
    min_nn_ratio: float = 0.5,
    columns: Sequence[str] = FEATURES,
) -> tuple[dict[str, float], pd.DataFrame]:
    """Are the generated avatars new, or copies of parents?

    For each generated avatar: the distance to its nearest parent, in standardised feature space
    (z-scores by the parents' mean and std), in descriptor space (`descriptor_distances`), and
    in descriptor space with every avatar at unit reach (shape only: a parent redrawn at another
    size, as a size-factored generator could, is still a copy of its shape).
    The reference is each parent's distance to its nearest *other* parent: genuinely new draws
    from the parents' distribution sit about that far from the parents. A generated avatar is a
    copy when its nearest-parent descriptor or shape distance is below `copy_factor` times the
    median parent-to-parent distance of the same kind. The population is flagged (``copying``)
    when more than `max_copy_rate` are copies, or when its median nearest-parent descriptor or
    shape distance is below `min_nn_ratio` of the parents' median (new draws give ≈ 1; a generator that only jitters
    its parents or collapses onto them gives ≪ 1).

    Parameters
    ----------
    parent_features, features : pandas.DataFrame
        Feature tables, rows aligned with `parents` and `generated`.
    parents, generated : AvatarSet
        Descriptors, at physical size (see `physical`).

    Returns
    -------
    summary : dict
        ``feature_nn_ratio``, ``descriptor_nn_ratio`` and ``shape_nn_ratio`` (median
        nearest-parent distance of the generated over the parents' median leave-one-out
        distance: ≈ 1 for new draws, ≪ 1 for copies), ``feature_copy_rate``,
        ``descriptor_copy_rate`` and ``shape_copy_rate`` (fraction under the threshold),
        ``copying`` (1.0 when flagged, else 0.0).
    per_avatar : pandas.DataFrame
        Per generated avatar: nearest parent (name), the three distances, and the ``copy`` flag.
    """
    from scipy.spatial import cKDTree

    if len(parents) < 2:
        raise ValueError(f"novelty needs at least 2 parents, got {len(parents)}")
    if len(generated) == 0:
        raise ValueError("novelty: the generated population is empty")
    if len(parent_features) != len(parents) or len(features) != len(generated):
        raise ValueError("novelty: feature tables and avatar sets have different lengths")
    zp = _standardised(parent_features, parent_features, columns)
    zg = _standardised(features, parent_features, columns)
    okp, okg = np.all(np.isfinite(zp), axis=1), np.all(np.isfinite(zg), axis=1)
    tree = cKDTree(zp[okp])
    ref_f = tree.query(zp[okp], k=2)[0][:, 1]
    dg_f = np.full(len(zg), np.nan)
    dg_f[okg] = tree.query(zg[okg], k=1)[0]
    ref_d = nearest_descriptors(parents, parents, canonical=canonical, exclude_self=True)[1]
    nearest, dg_d = nearest_descriptors(generated, parents, canonical=canonical)
    # the same at unit reach: a parent's shape redrawn at another size is a copy of its shape
    dg_s, med_s = nearest_shapes(generated, parents, canonical=canonical)
    med_f, med_d = float(np.median(ref_f)), float(np.median(ref_d[np.isfinite(ref_d)]))
    copy = (dg_d < copy_factor * med_d) | (dg_s < copy_factor * med_s)
    summary = {
        "feature_nn_ratio": float(np.nanmedian(dg_f) / med_f) if med_f > 0 else math.nan,
        "descriptor_nn_ratio": float(np.median(dg_d) / med_d) if med_d > 0 else math.nan,
        "shape_nn_ratio": float(np.median(dg_s) / med_s) if med_s > 0 else math.nan,
        "feature_copy_rate": float(np.nanmean(dg_f[okg] < copy_factor * med_f)) if okg.any() else math.nan,
        "descriptor_copy_rate": float(np.mean(dg_d < copy_factor * med_d)),
        "shape_copy_rate": float(np.mean(dg_s < copy_factor * med_s)),
    }
    summary["copying"] = float(
        np.mean(copy) > max_copy_rate or min(summary["descriptor_nn_ratio"], summary["shape_nn_ratio"]) < min_nn_ratio
    )
    per = pd.DataFrame(
        {
            "nearest_parent": [parents.names[j] for j in nearest],
            "descriptor_distance": dg_d,
            "shape_distance": dg_s,
            "feature_distance": dg_f,
            "copy": copy,
        },
        index=pd.Index(generated.names, name="name"),
    )
    return summary, per


# --- baselines --------------------------------------------------------------------------------


def _valid_draws(name: str, sample, count: int, validate: Mapping | None, max_draws: int | None) -> tuple[np.ndarray, dict]:
    """`count` descriptors (count, n, 4) from `sample(size) -> (size, n, 4)`, kept as generation keeps clones.

    With `validate` (`mbgen.generate.check_solids` keywords, as generation's `validity_options`
    gives them), draws that are not one valid solid are rejected and more are drawn
    (`mbgen.generate.draw_until`), so a baseline is compared on the same footing as the clones;
    without it, draws without a positive weight are the only ones rejected.
    """
    from mbgen.generate import check_solids, draw_until

    def draw(size, _round):
        v = sample(size)
        v[..., 0] = np.maximum(v[..., 0], 0.0)
        if validate is None:
            ok = np.any(v[..., 0] > 0, axis=1)
            why = {"empty": int((~ok).sum())}
        else:
            ok, why, _ = check_solids(v, **validate)
        return (v[ok],), why

    cap = int(max_draws) if max_draws is not None else 100 * int(count)
    got = draw_until(draw, count, max_draws=cap, batch=max(int(count), 1000))
    if len(got.kept[0]) < count:
        raise ValueError(f"{name} baseline: {count} valid draws asked, {got.summary()} before the cap of {cap} draws")
    return got.kept[0], {"drawn": got.drawn, "accepted": got.accepted, "acceptance_rate": got.acceptance_rate,
                         "rejected": got.reasons}


def gaussian_baseline(parents: AvatarSet, count: int, rng: np.random.Generator | int, *, variance: float = 0.999,
                      validate: Mapping | None = None, max_draws: int | None = None) -> AvatarSet:
    """A Gaussian model of the flattened descriptors (PCA), sampled until `count` are kept.

    The parents' vectors (N, 4n) at physical size get their mean and the principal components
    that explain `variance` of the total variance; samples are mean + Σ_j z_j σ_j v_j with
    z ~ N(0, 1). Negative weights are cleaned to 0 as in generation; with `validate` (the
    keywords of `mbgen.generate.check_solids`) samples that are not one valid solid are rejected
    and redrawn as generation rejects clones, else only samples with no positive weight are.
    At most `max_draws` (default 100 `count`) samples are drawn; the acceptance rate is in `meta`.
    """
    rng = np.random.default_rng(rng)
    p = parents.physical()
    if len(p) < 2:
        raise ValueError(f"gaussian baseline needs at least 2 parents, got {len(p)}")
    if not 0 < variance <= 1:
        raise ValueError(f"gaussian baseline: variance must be in (0, 1], got {variance}")
    x = p.vectors()
    mean = x.mean(axis=0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    sd = s / math.sqrt(len(x) - 1)
    frac = np.cumsum(sd**2) / max(np.sum(sd**2), np.finfo(float).tiny)
    q = int(np.searchsorted(frac, variance - 1e-12) + 1)

    def sample(size):
        z = rng.standard_normal((size, q))
        return (mean + (z * sd[:q]) @ vt[:q]).reshape(size, -1, 4)

    v, report = _valid_draws("gaussian", sample, count, validate, max_draws)
    return AvatarSet.from_descriptors(
        v, names=[f"gaussian_{i:05d}" for i in range(count)],
        units=parents.units, source="baseline:gaussian", meta={"components": q, "variance": variance, **report},
    )


def jitter_baseline(parents: AvatarSet, count: int, rng: np.random.Generator | int, *, jitter: float = 0.05,
                    validate: Mapping | None = None, max_draws: int | None = None) -> AvatarSet:
    """Parents drawn with replacement and perturbed: centres by N(0, (jitter·R)²), weights by exp(jitter·N(0, 1)).

    R = sqrt(Σ k) is the parent's reach (every point of the solid lies within R of a control
    point), so `jitter` is relative to the grain's size. With `validate`, draws that are not one
    valid solid are redrawn, as in `gaussian_baseline`.
    """
    rng = np.random.default_rng(rng)
    p = parents.physical()
    if len(p) == 0:
        raise ValueError("jitter baseline: no parents")
    if jitter < 0:
        raise ValueError(f"jitter baseline: jitter must be >= 0, got {jitter}")

    def sample(size):
        pick = rng.integers(0, len(p), size)
        k = p.k[pick]
        c = p.centers[pick] + rng.standard_normal(p.centers[pick].shape) * (jitter * reach(k))[:, None, None]
        k = k * np.exp(jitter * rng.standard_normal(k.shape))
        return np.concatenate([k[..., None], c], axis=-1)

    if validate is None:
        v, report = sample(count), {}
    else:
        v, report = _valid_draws("jitter", sample, count, validate, max_draws)
    return AvatarSet(
        k=v[..., 0], centers=v[..., 1:], names=[f"jitter_{i:05d}" for i in range(count)],
        units=parents.units, source="baseline:jitter", meta={"jitter": jitter, **report},
    )


# --- report -----------------------------------------------------------------------------------


def comparison_markdown(tables: Mapping[str, pd.DataFrame], novel: Mapping[str, Mapping[str, float]], units: str = "") -> str:
    """The Markdown table: per feature the parents' mean ± std, then each generator's errors."""
    names = list(tables)
    first = tables[names[0]]
    head = ["feature", "parents mean ± std"]
    for g in names:
        head += [f"{g} mean err %", f"{g} std err %", f"{g} KS", f"{g} W1/σ"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key in first.index:
        r = first.loc[key]
        unit = feature_unit(key, units)
        label = f"{key} ({unit})" if unit else key
        cells = [label, f"{r.parent_mean:.4g} ± {r.parent_std:.3g}"]
        for g in names:
            t = tables[g].loc[key]
            cells += [f"{100 * t.mean_err:.2f}", f"{100 * t.std_err:.2f}", f"{t.ks:.3f}", f"{t.w1:.3f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| generator | n | descriptor NN ratio | descriptor copy rate | shape NN ratio | shape copy rate | feature NN ratio | copying? |",
              "|---|---|---|---|---|---|---|---|"]
    for g in names:
        s = novel.get(g, {})
        n = int(tables[g]["n"].max())
        lines.append(
            f"| {g} | {n} | {s.get('descriptor_nn_ratio', math.nan):.3f} | {s.get('descriptor_copy_rate', math.nan):.3f} | "
            f"{s.get('shape_nn_ratio', math.nan):.3f} | {s.get('shape_copy_rate', math.nan):.3f} | "
            f"{s.get('feature_nn_ratio', math.nan):.3f} | {'**yes**' if s.get('copying') else 'no'} |"
        )
    lines += [
        "",
        "Errors are |generated − parents| / parents of the mean and std (paper Appendix B); KS is the two-sample "
        "Kolmogorov–Smirnov statistic; W1/σ the Wasserstein-1 distance over the parents' std. NN ratio: median "
        "nearest-parent distance of the generated over the parents' median nearest-other-parent distance (≈ 1 for "
        "new grains, ≪ 1 for copies); shape: the same with every avatar at unit reach (size ignored).",
    ]
    return "\n".join(lines) + "\n"
