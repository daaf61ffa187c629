"""New avatars from the trained style-learner (paper §2.3, §3.4; SPEC §4); the stage is mbgen.stages.generate.

* sampling: z from the prior (`mbgen.latent_prior`: N(0, I), the paper's, or the parents' aggregate
  posterior, the default) with each clone's size and aspects → decoder → standardisation undone → anomaly cleaning (k < 0 → 0) →
  validity check (the solid is not empty at the check grid; optionally one connected piece);
* latent arithmetic: noise around a parent, interpolation between two parents, and
  addition/subtraction z₃ + w (z₁ − z₂), each written by the stage as avatars, STL meshes and a picture strip;
* selection (`generate.select=matched`, the default): from a pool of several times the clones asked, the
  ones whose mesh aspect ratios, sphericity and volume follow the parents' (`select_matched`);
* targeted generation: clones whose shape features fall in requested ranges, drawn along an
  attribute direction in latent space (mean latent of parents high in the feature minus those
  low in it) and kept by rejection, with the acceptance rate reported.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Mapping, Sequence

import jax
import numpy as np
from scipy import ndimage

from mbgen.features import feature_key
from mbgen.grid import occupied_box, radius_field_on_grid
from mbgen.metaball import AvatarSet, grid_mesh

log = logging.getLogger(__name__)

__all__ = [
    "Delivery",
    "clip_negative_weights",
    "check_solids",
    "draw_until",
    "draw_clone_factors",
    "draw_clone_inputs",
    "widen_factors",
    "validity_options",
    "reject_copies",
    "match_descriptors",
    "select_matched",
    "selection_descriptors",
    "sample_latents",
    "decode_latents",
    "noise_latents",
    "interpolate_latents",
    "add_latents",
    "attribute_direction",
    "targeted_generation",
]

def clip_negative_weights(desc: np.ndarray) -> np.ndarray:
    """k < 0 → 0 (a negative weight would carve the solid; SPEC §4); desc (N, n, 4), copied."""
    desc = np.array(desc, dtype=np.float32, copy=True)
    desc[..., 0] = np.maximum(desc[..., 0], 0.0)
    return desc


def sample_latents(key: jax.Array, count: int, latent: int) -> np.ndarray:
    """z ~ N(0, I), shape (count, latent)."""
    return np.asarray(jax.random.normal(key, (int(count), int(latent))))


def decode_latents(model, standardizer, z, reach=None, cond=None) -> np.ndarray:
    """Latents (N, latent) → anomaly-cleaned descriptors (N, n, 4).

    Physical units for a joint model; a size-factored model needs `reach` (N,) for physical
    units and gives unit-reach shapes without it; a conditional model needs `cond` (N, C)
    (see `mbgen.vae.train.decode`).
    """
    from mbgen.vae.train import decode

    return clip_negative_weights(decode(model, standardizer, z, reach, cond))


def sample_factors(standardizer, key: jax.Array, count: int):
    """What a clone draws beside z: (reach (count,) or None for a joint model, conditions (count, C)
    or None for an unconditional one), from the parents' fitted distributions."""
    reach = None if standardizer.size == "joint" else standardizer.sample_reach(jax.random.fold_in(key, 1), count)
    cond = standardizer.sample_conditions(jax.random.fold_in(key, 2), count) if standardizer.condition_dim else None
    return reach, cond


def draw_clone_factors(standardizer, key: jax.Array, z, *, kind: str = "independent", pick=None, mu=None,
                       logvar=None, log_reach=None, cond=None, ridge: float = 0.0, jitter: float = 0.25,
                       prior: str = "standard"):
    """(reach, conditions) of clones with latents z (count, L), as `sample_factors` returns them.

    ``independent``: `sample_factors` itself (the same draw with this key). ``conditional`` /
    ``parent``: drawn jointly with z from the parents' (μ_i, log reach_i, conditions_i)
    (`mbgen.latent_prior.draw_factors`); `pick` is each draw's parent (aggregate prior), `prior`
    the prior z was drawn from.
    """
    from mbgen.latent_prior import FACTOR_DRAWS, draw_factors

    count = len(z)
    if kind not in FACTOR_DRAWS:
        raise ValueError(f"generate.factors: '{kind}' is not one of {list(FACTOR_DRAWS)}")
    factored, nc = standardizer.size != "joint", standardizer.condition_dim
    if kind == "independent" or not (factored or nc):
        return sample_factors(standardizer, key, count)
    cols = ([np.asarray(log_reach, np.float64).reshape(-1, 1)] if factored else []) + \
        ([np.asarray(cond, np.float64).reshape(len(mu), -1)] if nc else [])
    f = draw_factors(jax.random.fold_in(key, 4), z, kind=kind, mu=mu, logvar=logvar, factors=np.concatenate(cols, 1),
                     pick=pick, ridge=ridge, jitter=jitter, prior=prior)
    reach = np.exp(f[:, 0].astype(np.float64)) if factored else None
    return reach, (f[:, int(factored):] if nc else None)


def widen_factors(reach, cond, parent_log_reach, parent_cond, spread: float):
    """The clones' factors with each one's deviation from the parents' mean times `spread`: log reach
    (size) and conditions (aspects), z left alone. The pool of generate.select=matched is a proposal
    that `select_matched` brings back to the parents' distribution, so it may reach wider than they
    do; the decoder follows its aspects with a gain below 1, so a pool drawn at the parents' own spread
    lacks the elongated and flat tails (experiments/small_data, "Small sets: stopped on novelty, a
    wider pool"). Widening z instead breaks clones into pieces (ottawa_10: 31 % of draws at 1.25 x).
    `spread` 1 returns the inputs."""
    if spread == 1.0:
        return reach, cond
    if reach is not None:
        mean = float(np.mean(parent_log_reach))
        reach = np.exp(mean + spread * (np.log(np.asarray(reach, np.float64)) - mean))
    if cond is not None and np.size(cond):
        mean = np.asarray(parent_cond, np.float64).mean(axis=0)
        cond = (mean + spread * (np.asarray(cond, np.float64) - mean)).astype(np.float32)
    return reach, cond


def draw_clone_inputs(standardizer, key: jax.Array, count: int, latent: int, *, prior: str, prior_scale: float,
                      factors: str, jitter: float, ridge: float, mu, logvar, log_reach, cond):
    """What a round of `count` clones decodes, drawn as the generate stage draws it: latents z
    (`mbgen.latent_prior.sample_prior`: `prior` at `prior_scale`) and beside them (reach, conditions)
    (`draw_clone_factors`: `factors`), from the parents' posteriors (mu, logvar), log reaches and
    conditions. Returns (z, reach or None, conditions or None)."""
    from mbgen.latent_prior import sample_prior

    z, pick = sample_prior(key, count, latent, kind=prior, mu=mu, logvar=logvar, scale=prior_scale, with_pick=True)
    # a size-factored model draws each clone's size, a conditional one its aspects: apart from z
    # from the parents' fitted normals (factors=independent), or jointly with z (conditional,
    # parent, smoothed; mbgen.latent_prior); the keys are folded from the sampling key, so z is the same
    # draw as an unconditional joint model's
    reach, c = draw_clone_factors(standardizer, key, z, kind=factors, pick=pick, mu=mu, logvar=logvar,
                                  log_reach=log_reach, cond=cond, ridge=ridge, jitter=jitter, prior=prior)
    return z, reach, c


@dataclasses.dataclass
class Delivery:
    """What `draw_until` kept: `kept` holds the first `count` accepted rows of each array the draws
    returned; `accepted` counts all accepted ones (the last round may overshoot `count`)."""

    kept: tuple
    drawn: int
    accepted: int
    rounds: int
    reasons: dict

    @property
    def acceptance_rate(self) -> float:
        return self.accepted / max(self.drawn, 1)

    def summary(self) -> str:
        why = ", ".join(f"{v} {k}" for k, v in self.reasons.items() if v) or "none"
        return (f"{len(self.kept[0])} kept: {self.accepted} accepted of {self.drawn} drawn in {self.rounds} "
                f"round(s) (acceptance rate {self.acceptance_rate:.3f}; rejected: {why})")


def draw_until(draw, count: int, *, max_draws: int, batch: int) -> Delivery:
    """Draw rounds of candidates until `count` are accepted or `max_draws` are drawn.

    Parameters
    ----------
    draw : callable (size, round) -> (tuple of arrays, reasons)
        Draws `size` candidates in round `round` and returns the accepted ones (arrays aligned on
        their first axis) and a dict of rejection counts by reason.
    count : int
        Candidates wanted.
    max_draws : int
        The cap on candidates drawn in all.
    batch : int
        The most candidates drawn in one round (bounds the memory of the validity grids).

    Returns
    -------
    Delivery
        Fewer than `count` kept when the cap was reached; the caller decides whether that is an error.

    Notes
    -----
    The first round draws `count`; each later one draws what is missing over the acceptance rate
    so far (with a margin), so a few rounds deliver without decoding far more than needed.
    """
    count, max_draws, batch = int(count), int(max_draws), int(batch)
    if count < 1 or max_draws < 1 or batch < 1:
        raise ValueError(f"draw_until: count, max_draws and batch must be >= 1; got {count}, {max_draws}, {batch}")
    parts, drawn, accepted, rounds, reasons = [], 0, 0, 0, {}
    while accepted < count and drawn < max_draws:
        missing = count - accepted
        size = missing if drawn == 0 else int(np.ceil(1.2 * missing * drawn / max(accepted, 1))) + 8
        size = min(size, batch, max_draws - drawn)
        arrays, why = draw(size, rounds)
        for key, val in why.items():
            reasons[key] = reasons.get(key, 0) + int(val)
        parts.append(tuple(arrays))
        accepted += len(arrays[0])
        drawn += size
        rounds += 1
    kept = tuple(np.concatenate(cols)[:count] for cols in zip(*parts))
    return Delivery(kept=kept, drawn=drawn, accepted=accepted, rounds=rounds, reasons=reasons)


def round_key(key: jax.Array, round_: int) -> jax.Array:
    """The key of delivery round `round_`: `key` itself first (so one round is the draw of old), then
    keys folded apart from the ones `sample_factors` folds out of `key`."""
    return key if round_ == 0 else jax.random.fold_in(jax.random.fold_in(key, 3), round_)


def reject_copies(desc, parent_desc, copy_factor: float) -> np.ndarray:
    """Which avatars (N, n, 4) copy a parent's shape: nearer a parent (`mbgen.compare.nearest_shapes`,
    size ignored) than `copy_factor` times the parents' median nearest-other-parent distance."""
    from mbgen.compare import nearest_shapes

    dist, median = nearest_shapes(AvatarSet.from_descriptors(desc), AvatarSet.from_descriptors(parent_desc))
    return dist < copy_factor * median


# most targets of `match_descriptors` assigned in one cost matrix (2,000 x a pool share of 10,000: 160 MB)
SELECT_BLOCK = 2000
# the kernel width of the selection's targets, as a multiple of the parents' std (`descriptor_targets`)
SELECT_JITTER = 0.5


# fewest avatars whose meshing `selection_descriptors` shares with spawned workers: a worker's start-up
# (~1.5-2.5 s of CPU, `mbgen.features`) is what 300-500 avatars take to mesh at ~5 ms each, and the first
# two tasks queued for it wait for it, so below ~1,000 one process is as quick (the default pool is 5,000)
SELECT_SPAWN_MIN = 1000


def selection_descriptors(desc, *, workers: int = 1) -> np.ndarray:
    """What `select_matched` matches, per avatar (N, n, 4) in its own units: the two aspect ratios of
    its mesh, L_s / L_i and L_i / L_l (the extents along its principal axes, of which the evaluate stage's
    CSF is made), its sphericity φ and the log of its volume (`mbgen.features.mesh_measures`, the
    evaluate stage's mesh at its default resolution, 48), shape (N, 4); a row is NaN for an avatar that
    cannot be meshed or whose mesh is flat (as `shape_features` refuses it).

    Why these: the control points' aspect ratios, matched before, left CSF's mean 1.6-3.1 % low on every
    set (the mesh of a clone is not as flat as its control points say), and without the volume the
    choice chose sizes as well (ottawa_290: V mean +3.2 %, KS rejecting V, D_n, D_s and D_ns;
    experiments/clone_spread, "Targets around the parents"). D_ns, C and the sizes A, D_n, D_s are
    not matched, so the evaluate stage's errors on them are a check of the choice, not a restatement
    of it. ~5 ms per avatar and core on the development VM (a pool of 5,000 meshed and chosen in 16-18 s
    in one process, 10-14 s in two, in the default run of 2026-12-25, README); `workers`
    processes share them (`mbgen.features.mesh_measures`) when there are at least SELECT_SPAWN_MIN.
    """
    from mbgen.features import mesh_measures, sphericity

    m = mesh_measures(desc, errors="nan", workers=int(workers) if len(desc) >= SELECT_SPAWN_MIN else 1)
    out = np.full((len(m), 4), np.nan)
    # a flat mesh, which the evaluate stage cannot measure (`shape_features`), is not chosen either
    ok = np.isfinite(m).all(axis=1) & (m[:, 1] > 0) & (m[:, 2] > 1e-6 * m[:, 4])
    for i in np.flatnonzero(ok):
        a, v, ls, li, ll = m[i]
        out[i] = ls / li, li / ll, sphericity(v, a), math.log(v)
    return out


def select_matched(desc, parent_desc, count: int, seed, *, jitter: float | None = SELECT_JITTER,
                   workers: int = 1) -> np.ndarray:
    """The sorted indices of `count` of the avatars `desc` (N, n, 4) whose mesh aspect ratios, sphericity
    and volume (`selection_descriptors`) are spread as the parents' `parent_desc` (M, n, 4) are:
    `match_descriptors` of their descriptors, towards targets drawn around the parents'
    (`descriptor_targets` with `jitter`).

    Why: the decoder follows the aspects it is given with a gain below 1 off the parents' posteriors,
    so the clones' aspects, and with them CSF and D_ns, spread 13-28 % less than the parents'
    (experiments/clone_spread). No avatar is changed or taken twice; where the pool holds too few
    avatars in a tail, its most extreme ones are taken, so a larger pool comes nearer the parents.
    A density-ratio resampling of the same pool (weights N(s; parents) / N(s; pool)) was tried
    beside it: on the default data set its weights put nearly all the mass on a few extreme clones
    (effective sample size 1 % of the pool), which a one-to-one assignment cannot do
    (experiments/clone_spread, "Clones chosen from a pool"). An avatar of the pool that cannot be
    meshed is never chosen. `workers`: the processes that mesh the pool (`selection_descriptors`).
    """
    if len(desc) < int(count):  # before the pool is meshed
        raise ValueError(f"select_matched: a pool of {len(desc)} avatars cannot give {int(count)}")
    return match_descriptors(selection_descriptors(desc, workers=workers), selection_descriptors(parent_desc),
                             count, seed, jitter=jitter)


def descriptor_targets(parent_s, count: int, rng, *, jitter: float | None = SELECT_JITTER) -> np.ndarray:
    """`count` targets (count, D) for the parents' descriptors `parent_s` (M, D) to be matched to.

    jitter None: drawn from a normal fitted to the parents (their mean and sample covariance Σ). A
    number j > 0: a shrunk smoothed bootstrap with a kernel shaped like Σ (after Silverman 1986,
    §6.4.1): a parent s_i drawn uniformly, t = m + (s_i − m + j c L ε) / sqrt(1 + j²) with L L' = Σ,
    ε ~ N(0, I) and c² = 1 + 1 / (M j²). Silverman's form keeps the parents' covariance with ddof 0;
    the factor c (ours) makes the targets' distribution keep their mean and sample covariance with
    ddof 1, the evaluate stage's std, and they follow the parents' shape (skew, clusters) where a
    normal does not. j scales the kernel's std (j c σ, 0.59 σ at j = 0.5 and M = 10). j = 0: the
    parents themselves, drawn with replacement (their covariance with ddof 0, not the limit j → 0).
    """
    sp = np.asarray(parent_s, np.float64)
    m, dim = sp.shape
    mean, cov = sp.mean(0), np.cov(sp, rowvar=False).reshape(dim, dim)
    if jitter is None:
        return rng.multivariate_normal(mean, cov, size=count)
    if not (jitter >= 0 and math.isfinite(jitter)):
        raise ValueError(f"descriptor_targets: jitter must be finite and >= 0, or None; got {jitter}")
    pick = rng.integers(0, m, size=count)
    if jitter == 0:
        return sp[pick].copy()
    # the bootstrap alone has the parents' covariance with ddof 0, (M - 1) / M Σ; the kernel adds the rest
    j = float(jitter)
    w, v = np.linalg.eigh(cov)  # Σ is positive semi-definite and may be singular: its root by eigh
    root = v * np.sqrt(np.maximum(w, 0.0)) * math.sqrt(1.0 + 1.0 / (m * j * j))
    eps = rng.standard_normal((count, dim))
    return mean + (sp[pick] - mean + j * eps @ root.T) / math.sqrt(1.0 + j * j)


def match_descriptors(s, parent_s, count: int, seed, *, jitter: float | None = SELECT_JITTER) -> np.ndarray:
    """The sorted indices of `count` rows of the pool's descriptors s (N, D) spread as the parents'
    descriptors `parent_s` (M, D) are.

    `count` targets are drawn around the parents' rows (`descriptor_targets` with `jitter`: a smoothed
    bootstrap that keeps their mean and covariance; None, a normal fitted to them), and each is given its own row of the pool by the assignment of least total squared distance (in
    units of the parents' std per descriptor; `scipy.optimize.linear_sum_assignment`). Rows with a
    NaN (an avatar that could not be measured) are never chosen, and parents' such rows not fitted.

    Raises
    ------
    ValueError
        Fewer measurable rows than `count`, or fewer than two measurable parents.
    """
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

    s, sp, count = np.asarray(s, np.float64), np.asarray(parent_s, np.float64), int(count)
    if len(s) < count:
        raise ValueError(f"select_matched: a pool of {len(s)} avatars cannot give {count}")
    sp = sp[np.isfinite(sp).all(1)]
    if len(sp) < 2:
        raise ValueError(f"select_matched: needs at least 2 measurable parents to fit their spread, got {len(sp)}")
    measurable = np.flatnonzero(np.isfinite(s).all(1))
    if len(measurable) < count:
        raise ValueError(f"select_matched: {len(measurable)} of a pool of {len(s)} avatars can be meshed, "
                         f"fewer than {count}")
    s = s[measurable]
    rng = np.random.default_rng(seed)
    targets = descriptor_targets(sp, count, rng, jitter=jitter)
    scale = sp.std(0)
    scale = np.where(scale > 0, scale, 1.0)
    # blocks of at most SELECT_BLOCK targets, each assigned within its own share of the pool, bound the
    # cost matrix's memory for a large count (100,000 clones); every share is at least its block's size
    blocks = max(1, -(-count // SELECT_BLOCK))
    out = []
    for tb, pb in zip(np.array_split(np.arange(count), blocks), np.array_split(np.arange(len(s)), blocks)):
        _, cols = linear_sum_assignment(cdist(targets[tb] / scale, s[pb] / scale, "sqeuclidean"))
        out.append(measurable[pb[cols]])
    return np.sort(np.concatenate(out))


def sized(standardizer, log_reach) -> np.ndarray | None:
    """Reaches exp(log_reach) for a size-factored model, None for a joint one (decode's `reach`)."""
    return None if standardizer.size == "joint" else np.exp(np.asarray(log_reach, dtype=np.float64)).reshape(-1)


def noise_latents(z, sigmas: Sequence[float], key: jax.Array) -> np.ndarray:
    """z + δ with δ ~ N(0, σ² I), one row per σ (paper Fig. 4); z (latent,) → (len(sigmas), latent)."""
    z = np.asarray(z)
    eps = np.asarray(jax.random.normal(key, (len(sigmas), z.shape[-1])))
    return z[None] + np.asarray(sigmas, dtype=np.float32)[:, None] * eps


def interpolate_latents(z1, z2, alphas: Sequence[float]) -> np.ndarray:
    """z₁ + α (z₂ − z₁), one row per α (paper Fig. 5)."""
    a = np.asarray(alphas, dtype=np.float32)[:, None]
    return np.asarray(z1)[None] + a * (np.asarray(z2) - np.asarray(z1))[None]


def add_latents(z1, z2, z3, weights: Sequence[float]) -> np.ndarray:
    """z₃ + w (z₁ − z₂), one row per w (paper Fig. 6)."""
    w = np.asarray(weights, dtype=np.float32)[:, None]
    return np.asarray(z3)[None] + w * (np.asarray(z1) - np.asarray(z2))[None]


# ---------------------------------------------------------------------------------------------
# validity and features on a grid of the solid


def solid_grids(desc, *, resolution: int = 24, coarse: int = 16, exact: bool = True):
    """f^(-1/2) of each avatar on a cube grid fitted to its solid, in two fixed-size passes.

    Any point of the solid lies within √(Σk) of some control point, which bounds the coarse pass
    (`coarse` nodes a side); the coarse pass's occupied cells (plus one) bound the fine pass of
    `resolution` cells. Both passes are `mbgen.grid.radius_field_on_grid`, the evaluation
    `mesh_metaball` meshes, on grids of fixed node counts, so every avatar's check costs the same.

    Parameters
    ----------
    desc : ndarray of shape (N, n, 4)
    exact : bool
        False: nodes away from the surface hold bounds of f^(-1/2) on their side of 1 instead
        (`mbgen.grid.radius_field_on_grid`): the same inside nodes and the same marching-cubes mesh.

    Returns
    -------
    values : ndarray of shape (N, r, r, r), r = resolution + 4
        f^(-1/2); the solid is values ≤ 1.
    origin : ndarray of shape (N, 3)
    spacing : ndarray of shape (N,)
    """
    desc = np.asarray(desc, np.float32)
    return _grids_in_boxes(desc, _solid_boxes(desc, coarse, exact), resolution, exact)


def _solid_boxes(desc, coarse: int, exact: bool = True):
    """The coarse pass of `solid_grids`: each avatar's box (a list of (low (3,), high (3,)), kept in
    the dtype the pass gives them) and whether it has no active control point ((N,) bool). It does
    not depend on the second pass's resolution, so the validity check's screen and its fine check
    share it."""
    desc = np.asarray(desc, np.float32)
    N = len(desc)
    k, c = desc[..., 0], desc[..., 1:]
    active = k > 0
    big = np.float32(1e30)
    lo = np.where(active[..., None], c, big).min(axis=1)
    hi = np.where(active[..., None], c, -big).max(axis=1)
    none = ~active.any(axis=1)
    lo[none], hi[none] = -1.0, 1.0
    reach = np.sqrt(np.maximum(k.sum(axis=1), 1e-12))[:, None]
    lo, hi = lo - reach, hi + reach
    h = (hi - lo).max(axis=1) / (coarse - 1)
    boxes = []
    for i in range(N):
        box = None
        if not none[i]:
            box = occupied_box(radius_field_on_grid(k[i], c[i], lo[i], h[i], (coarse,) * 3, exact=exact), lo[i], h[i])
        boxes.append(box if box is not None else (lo[i], lo[i] + h[i] * (coarse - 1)))
    return boxes, none


def _grid_frames(boxes, resolution: int):
    """Origin (N, 3) and spacing (N,) of the `resolution` grids in `boxes` (`_solid_boxes`)."""
    N = len(boxes[0])
    r = resolution + 4
    origin = np.empty((N, 3), np.float32)
    spacing = np.empty(N, np.float32)
    for i, (a, b) in enumerate(boxes[0]):
        step = float((b - a).max()) / resolution
        centre = 0.5 * (a + b)
        # an off-node shift keeps grid nodes off the surface of symmetric solids, where
        # marching cubes would emit degenerate triangles and leave holes after cleaning
        origin[i] = centre - step * ((r - 1) / 2.0 - 0.371)
        spacing[i] = step
    return origin, spacing


def _grids_in_boxes(desc, boxes, resolution: int, exact: bool):
    """The second pass of `solid_grids` on the boxes of its first (`_solid_boxes`)."""
    k, c = desc[..., 0], desc[..., 1:]
    none = boxes[1]
    r = resolution + 4
    origin, spacing = _grid_frames(boxes, resolution)
    values = np.full((len(desc), r, r, r), np.inf, np.float32)
    for i in range(len(desc)):
        if not none[i]:
            values[i] = radius_field_on_grid(k[i], c[i], origin[i], spacing[i], (r,) * 3, exact=exact)
    return values, origin, spacing


# the 8 corners of a grid cell, as offsets from its low corner
_CELL_CORNERS = np.array([[i, j, l] for i in (0, 1) for j in (0, 1) for l in (0, 1)])


def _cell_corner_nodes(centers, origin, spacing, shape):
    """The 8 corner nodes of the grid cell holding each control point: indices (m, 8, 3), clipped to
    the grid of `shape`, and whether each corner lies on it (m, 8)."""
    cell = np.floor((centers - origin) / spacing).astype(np.int64)
    corners = cell[:, None, :] + _CELL_CORNERS[None]
    shape = np.asarray(shape)
    on_grid = np.all((corners >= 0) & (corners < shape), axis=-1)
    return np.clip(corners, 0, shape - 1), on_grid


def _count_pieces(inside, origin, spacing, k, centers, structure) -> int:
    """Connected pieces of one solid on its grid, the ones too small for the grid included.

    Every active control point lies inside the solid (f → ∞ at its centre), and every piece of
    the solid holds one: f is subharmonic away from the centres (Δ(1/r²) = 2/r⁴ > 0), so a piece
    without a centre would have f ≤ 1 inside by the maximum principle. A control point none of
    whose cell's corner nodes is inside (or that lies off the grid, where the mesh of the same
    box cannot reach) therefore sits in a piece below the grid spacing, detached from the
    labelled ones: one more piece than the labelling sees.
    """
    # the pieces lie in the box of the inside nodes, so only that box is labelled: the same count
    # (the fine check's cube is much larger than an elongated solid; issue #17), and a corner node
    # has a label exactly when it is inside
    span = [np.flatnonzero(inside.any(axis=tuple(b for b in range(3) if b != a))) for a in range(3)]
    count = 0
    if len(span[0]):
        box = inside[span[0][0] : span[0][-1] + 1, span[1][0] : span[1][-1] + 1, span[2][0] : span[2][-1] + 1]
        count = ndimage.label(box, structure=structure)[1]
    at, on_grid = _cell_corner_nodes(centers[k > 0], origin, spacing, inside.shape)
    seen = on_grid & inside[at[..., 0], at[..., 1], at[..., 2]]
    stray = ~seen.any(axis=1)
    return int(count) + int(stray.any())


def _take_boxes(boxes, index):
    """The boxes (`_solid_boxes`) of the avatars at `index`."""
    return [boxes[0][i] for i in index], boxes[1][index]


# how far from the level f = 1 a corner's float64 field must be for `_strays_with_a_solid_node` to
# trust its side: as `mbgen.grid._MARGIN`, well above the float32 rounding of the grid's own sum
_CORNER_MARGIN = 1e-4


def _corner_fields(desc_i, origin_i, spacing_i, r: int, points=None):
    """The float64 field at the 8 corner nodes of each active control point's cell (or of the cells
    of the control points at index `points`) on one avatar's grid of r³ nodes (the node coordinates
    `radius_field_on_grid` builds): (f (m, 8), on_grid (m, 8))."""
    k, c = desc_i[:, 0], desc_i[:, 1:]
    at, on_grid = _cell_corner_nodes(c[k > 0] if points is None else c[points], origin_i, spacing_i, (r,) * 3)
    nodes = np.arange(r)
    axes = [origin_i[a] + spacing_i * nodes for a in range(3)]
    pos = np.stack([axes[a][at[..., a]] for a in range(3)], axis=-1).astype(np.float64)  # (m, 8, 3)
    d2 = np.sum((pos[:, :, None, :] - c[None, None].astype(np.float64)) ** 2, axis=-1)
    with np.errstate(divide="ignore"):
        return np.sum(k.astype(np.float64)[None, None] / d2, axis=-1), on_grid  # a node on a centre: inf


def _strays_with_a_solid_node(desc, origin, spacing, resolution: int) -> np.ndarray:
    """Which avatars have, on their `resolution` grid (origin (N, 3), spacing (N,), as
    `_grids_in_boxes` lays it out), a control point that `_count_pieces` counts as a stray piece
    and another whose cell has a corner node inside: two pieces at least, found from the cells'
    corner nodes alone, without the grid (issue #17: 297 of the 1,067 draws of the default run's
    gaussian baseline that the screen sends to the fine check have such a speck; the fine grid and
    its labelling cost ~21 ms each there at load ~3.4).

    The corners are the grid's nodes, their field is summed in float64 (`_corner_fields`), and a
    corner whose field lies within `_CORNER_MARGIN` of 1 (where the grid's float32 sum could fall
    on the other side) leaves its avatar undecided (False), as does an avatar with no stray or no
    inside corner: those get the full fine check.
    """
    r = resolution + 4
    out = np.zeros(len(desc), bool)
    for i in range(len(desc)):
        f, on_grid = _corner_fields(desc[i], origin[i], spacing[i], r)
        sure = (f > 1.0 + _CORNER_MARGIN) | (f < 1.0 - _CORNER_MARGIN)
        if not sure[on_grid].all():
            continue
        inside = on_grid & (f > 1.0)
        stray = ~inside.any(axis=1)
        out[i] = bool(stray.any() and inside.any())
    return out


def _apart_by_cell_bounds(desc, origin, spacing, screen: int, fine_origin, fine_spacing, fine: int) -> np.ndarray:
    """Which avatars are two pieces at least on their `fine` grid, settled from bounds of the field
    over the cells of their screen grid (origin (N, 3), spacing (N,), `screen` cells), without the
    fine grid (issue #17: most of the gaussian baseline's draws are pieces far apart, and the fine
    grid and its labelling were most of the evaluate stage's validity checks).

    A screen cell whose upper bound of f (`mbgen.grid.cells_reaching`, the cell widened by 1 % of
    its side) stays below 1 - `_CORNER_MARGIN` holds no node the fine grid counts as inside. The
    fine grid lies within the screen's (checked), and its spacing is smaller, so two 26-neighbouring
    fine nodes lie in the same or touching screen cells: a 26-connected piece of the fine grid lies
    in one 26-connected group of the other cells. When the active control points fall in two or
    more such groups, each group either holds a fine inside node (a labelled piece of its own) or
    leaves its control point's fine cell without an inside corner (a stray, which `_count_pieces`
    adds once); with one control point's fine cell having a corner surely inside (float64,
    `_CORNER_MARGIN` from the level), the fine count is 2 or more. Anything else is left undecided
    (False) for the fine check.
    """
    from mbgen.grid import cells_apart, cells_reaching

    rc, rf = screen + 4, fine + 4
    out = np.zeros(len(desc), bool)
    for i in range(len(desc)):
        k, c = desc[i, :, 0].astype(np.float64), desc[i, :, 1:].astype(np.float64)
        active = k > 0
        co, cs = origin[i].astype(np.float64), float(spacing[i])
        fo, fs = fine_origin[i].astype(np.float64), float(fine_spacing[i])
        top = co + cs * (rc - 1)
        if not (fs <= cs and np.all(fo >= co) and np.all(fo + fs * (rf - 1) <= top)):
            continue
        if not np.all((c[active] >= co) & (c[active] <= top)):
            continue
        axes = [co[a] + cs * np.arange(rc) for a in range(3)]
        reach = cells_reaching(np.maximum(k, 0.0), c, axes, 1.0 - _CORNER_MARGIN, widen=0.01 * cs)
        cell = np.clip(np.floor((c[active] - co) / cs).astype(np.int64), 0, rc - 2)
        if not cells_apart(reach, cell):
            continue
        # the witness: the heaviest control point's fine cell first (almost always enough), then all
        for points in ([int(np.argmax(k))], None):
            f, on_grid = _corner_fields(desc[i], fine_origin[i], fine_spacing[i], rf, points)
            if np.any(on_grid & (f > 1.0 + _CORNER_MARGIN)):
                out[i] = True
                break
    return out


def check_solids(desc, *, resolution: int = 24, coarse: int = 16, fine: int | None = 64,
                 max_pieces: int | None = 1):
    """Which avatars are valid solids; desc (N, n, 4).

    Connectedness is screened on the `resolution` grid and settled on the `fine` grid (the
    export mesh's resolution) for the avatars the screen does not clear. The screen clears an
    avatar when its inside nodes form one 6-connected piece (the stricter neighbourhood, so that
    pieces the coarse grid bridges diagonally go to the fine check) and every control point's
    cell touches that piece (`_count_pieces`: a speck smaller than the grid spacing is found by
    its control point, not by its nodes). The fine check counts 26-connected pieces the same way.
    Two pieces closer than one screen cell that the screen joins through inside nodes are not
    looked at again.

    Parameters
    ----------
    desc : ndarray of shape (N, n, 4)
    resolution, coarse : int
        The screen grid (`solid_grids`).
    fine : int or None
        Cells along the longest side of the fine check's grid; None settles on the screen grid.
    max_pieces : int or None
        More connected pieces than this is invalid; None does not check connectedness.

    Returns
    -------
    valid : ndarray of bool, shape (N,)
    reasons : dict with counts of "empty" (no control point with k > 0, or no grid node inside at
        this resolution) and "pieces" (more connected pieces than `max_pieces`)
    grids : (values, origin, spacing) of the screen from `solid_grids` (exact=False: bounds away from
        the surface), for meshing without re-evaluation
    """
    desc = np.asarray(desc, np.float32)
    # the check reads only which nodes are inside: bounds away from the surface serve (issue #17);
    # the coarse pass's boxes serve the screen and the fine check alike
    boxes = _solid_boxes(desc, coarse, exact=False)
    values, origin, spacing = _grids_in_boxes(desc, boxes, resolution, exact=False)
    inside = values <= 1.0
    empty = ~inside.reshape(len(inside), -1).any(axis=1)
    pieces = np.zeros(len(desc), bool)
    if max_pieces is not None:
        limit = int(max_pieces)
        face = ndimage.generate_binary_structure(3, 1)
        full = np.ones((3, 3, 3), bool)
        unsure = []
        for i in np.flatnonzero(~empty):
            count = _count_pieces(inside[i], origin[i], spacing[i], desc[i, :, 0], desc[i, :, 1:], face)
            if count > limit or (fine is not None and count > 1):
                unsure.append(i)
        unsure = np.asarray(unsure, np.int64)
        if fine is None:
            for i in unsure:
                pieces[i] = _count_pieces(inside[i], origin[i], spacing[i], desc[i, :, 0], desc[i, :, 1:], full) > limit
        elif len(unsure):
            if limit == 1:
                # two pieces on the fine grid settled without building it: pieces apart by more
                # than a screen cell where the field's bound stays outside, then a stray speck
                # beside a solid node, read from the corner nodes of the control points' cells
                fo, fs = _grid_frames(_take_boxes(boxes, unsure), int(fine))
                two = _apart_by_cell_bounds(desc[unsure], origin[unsure], spacing[unsure], int(resolution), fo, fs,
                                            int(fine))
                rest = ~two
                two[rest] = _strays_with_a_solid_node(desc[unsure[rest]], fo[rest], fs[rest], int(fine))
                pieces[unsure[two]] = True
                unsure = unsure[~two]
            # 16 fine grids at a time: all at once took ~1.3 MB each (a baseline's draws, mostly
            # several pieces, sent hundreds here: hundreds of MB to allocate and fill)
            for s in range(0, len(unsure), 16):
                part = unsure[s : s + 16]
                fv, fo, fs = _grids_in_boxes(desc[part], _take_boxes(boxes, part), int(fine), exact=False)
                for j, i in enumerate(part):
                    pieces[i] = _count_pieces(fv[j] <= 1.0, fo[j], fs[j], desc[i, :, 0], desc[i, :, 1:], full) > limit
    valid = ~empty & ~pieces
    return valid, {"empty": int(empty.sum()), "pieces": int(pieces.sum())}, (values, origin, spacing)


def validity_options(validate) -> dict:
    """`check_solids`' keywords from a generate.validate config (any object with its fields)."""
    opt = lambda v: None if v is None else int(v)
    return dict(resolution=int(validate.resolution), coarse=int(validate.coarse), fine=opt(validate.fine),
                max_pieces=opt(validate.max_pieces))


def _feature_table(desc, names, *, resolution, coarse, max_pieces, fine=None):
    from mbgen.features import shape_features

    valid, _, (vals, org, sp) = check_solids(desc, resolution=resolution, coarse=coarse, fine=fine,
                                              max_pieces=max_pieces)
    table = np.full((len(desc), len(names)), np.nan)
    for i in np.flatnonzero(valid):
        try:
            feats = shape_features(grid_mesh(vals[i], org[i], sp[i]))
        except ValueError:  # a candidate whose mesh cannot be measured (e.g. not closed) is not accepted
            valid[i] = False
            continue
        table[i] = [feats[n] for n in names]
    return valid, table


def _feature_ranges(ranges: Mapping) -> dict[str, tuple[float, float]]:
    """{feature key or alias: [low, high]} → {registry key: (low, high)}, checked."""
    out = {}
    for key, rng in ranges.items():
        where = f"generate.targeted.ranges.{key}"
        lo, hi = (float(x) for x in rng)
        if not lo <= hi:
            raise ValueError(f"{where}: need [low, high] with low <= high, got {list(rng)}")
        name = feature_key(key, where)
        if name in out:
            raise ValueError(f"{where}: feature '{name}' is given twice (by its key and an alias)")
        out[name] = (lo, hi)
    return out


def attribute_direction(mu, values, quantile: float = 0.25) -> np.ndarray:
    """Mean latent of parents with the feature in the top `quantile` minus those in the bottom one.

    mu (N, latent), values (N,) → (latent,). Parents with NaN feature values are left out.
    """
    ok = np.isfinite(values)
    mu, values = np.asarray(mu)[ok], np.asarray(values)[ok]
    if len(values) < 2:
        raise ValueError("attribute direction needs at least 2 parents with a valid feature value")
    lo_cut, hi_cut = np.quantile(values, [quantile, 1 - quantile])
    high, low = mu[values >= hi_cut], mu[values <= lo_cut]
    return high.mean(axis=0) - low.mean(axis=0)


def targeted_generation(model, standardizer, key, ranges: Mapping, *, parent_mu, parent_desc, count, max_candidates,
                        batch, strength, quantile, resolution, coarse, max_pieces, fine=None):
    """Clones whose features lie in `ranges`, drawn along attribute directions and kept by rejection.

    Candidates are z = ε + strength · Σ_f s_f d_f with ε ~ N(0, I), d_f the attribute direction of
    feature f and s_f = +1 when the range's middle lies above the parents' median (else −1);
    strength = 0 is plain rejection sampling from the prior. Rounds of candidates (`draw_until`,
    at most `batch` a round) are drawn until `count` are accepted or `max_candidates` are drawn.

    Returns
    -------
    desc : ndarray of shape (kept, n, 4), kept = min(count, accepted)
    report : dict with "candidates" (drawn), "accepted" (in range, of those drawn), "kept",
        "acceptance_rate" (accepted / candidates) and "direction_norm"
    """
    ranges = _feature_ranges(ranges)
    names = list(ranges)
    check = dict(resolution=resolution, coarse=coarse, max_pieces=max_pieces, fine=fine)
    shift = np.zeros(parent_mu.shape[1], np.float32)
    if strength:
        _, pf = _feature_table(parent_desc, names, **{**check, "max_pieces": None})
        for j, name in enumerate(names):
            d = attribute_direction(parent_mu, pf[:, j], quantile)
            lo, hi = ranges[name]
            sign = 1.0 if 0.5 * (lo + hi) >= np.nanmedian(pf[:, j]) else -1.0
            shift += sign * d

    def draw(size, round_):
        sub = jax.random.fold_in(key, round_)
        z = sample_latents(sub, size, parent_mu.shape[1]) + strength * shift
        desc = decode_latents(model, standardizer, z, *sample_factors(standardizer, sub, size))
        valid, table = _feature_table(desc, names, **check)
        ok = valid.copy()
        for j, name in enumerate(names):
            lo, hi = ranges[name]
            with np.errstate(invalid="ignore"):
                ok &= (table[:, j] >= lo) & (table[:, j] <= hi)
        return (desc[ok],), {"invalid": int((~valid).sum()), "out of range": int((valid & ~ok).sum())}

    got = draw_until(draw, count, max_draws=max_candidates, batch=batch)
    return got.kept[0], {
        "candidates": got.drawn,
        "accepted": got.accepted,
        "kept": len(got.kept[0]),
        "acceptance_rate": got.acceptance_rate,
        "direction_norm": float(np.linalg.norm(shift)),
    }
