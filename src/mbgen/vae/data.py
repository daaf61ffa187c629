"""Training data for the style-learner: descriptor checks, standardisation, augmentation, batches.

Descriptors are kept as arrays of shape (N, n, 4) with rows (k, x, y, z) per control point (the
layout of `Metaball.to_vector`). Both augmentations of paper §3.1 leave the solid unchanged:

* rotation: the field is a function of |x − x_i| only, so rotating every centre about the grain's
  centroid (the origin of the avatar frame) rotates the solid and nothing else;
* shuffling: the field is a sum over control points, so any permutation of them is the same solid.

All randomness comes in as JAX keys.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path


import jax
import jax.numpy as jnp
import numpy as np

from mbgen.metaball import (PRINCIPAL_FLIPS, AvatarSet, Metaball, centers_in_principal_frame, control_point_spread, reach,
                            scale_avatars)
from mbgen.io.files import atomic_write
from mbgen.vae.settings import CONDITION_NAMES, INACTIVE

__all__ = [
    "as_descriptors",
    "orient_descriptors",
    "random_rotations",
    "rotate_descriptors",
    "augment_rotations",
    "augment_stretches",
    "shuffle_control_points",
    "Standardizer",
    "match_slots",
    "park_inactive",
    "principal_aspects",
    "sample_batch",
    "sample_batch_rows",
]


def as_descriptors(data, *, n_control: int | None = None, where: str = "descriptor set") -> np.ndarray:
    """Check and stack a descriptor set into an array of shape (N, n, 4).

    Parameters
    ----------
    data : AvatarSet, ndarray of shape (N, n, 4) or (N, 4n), or sequence of Metaball / 1-D vectors
    n_control : int, optional
        Required control-point count (the model's); a mismatch is an error.
    where : str
        Name of the source, used in error messages (e.g. the file path).

    Raises
    ------
    ValueError
        Fewer than 2 avatars, mixed n, a length that is not 4n, NaN/inf, negative k, or the wrong n.
    """
    if isinstance(data, AvatarSet):
        arr = data.vectors()
    elif isinstance(data, np.ndarray) or isinstance(data, jax.Array):
        arr = np.asarray(data)
    else:
        rows = [m.to_vector() if isinstance(m, Metaball) else np.asarray(m).reshape(-1) for m in data]
        sizes = sorted({len(r) for r in rows})
        if len(sizes) > 1:
            raise ValueError(f"{where}: mixed descriptor lengths {sizes} (n = {[s / 4 for s in sizes]}); all avatars need the same n")
        arr = np.stack(rows) if rows else np.zeros((0, 0))
    if arr.ndim == 3:
        if arr.shape[-1] != 4:
            raise ValueError(f"{where}: descriptors of shape {arr.shape} need rows of (k, x, y, z), i.e. shape (N, n, 4)")
        arr = arr.reshape(len(arr), -1)
    if arr.ndim != 2:
        raise ValueError(f"{where}: descriptors must have shape (N, 4n) or (N, n, 4), got {arr.shape}")
    N, d = arr.shape
    if N < 2:
        raise ValueError(f"{where}: {N} avatar(s); the VAE needs at least 2 to learn a distribution")
    if d == 0 or d % 4:
        raise ValueError(f"{where}: descriptor length {d} is not a positive multiple of 4 (k, x, y, z per control point)")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr).all(axis=1))[0, 0])
        raise ValueError(f"{where}: NaN or infinite values (first at avatar {bad})")
    desc = arr.reshape(N, d // 4, 4).astype(np.float32)
    if np.any(desc[..., 0] < 0):
        bad = int(np.argwhere((desc[..., 0] < 0).any(axis=1))[0, 0])
        raise ValueError(f"{where}: negative k (first at avatar {bad}); k must be >= 0")
    if n_control is not None and desc.shape[1] != int(n_control):
        raise ValueError(f"{where}: avatars have n = {desc.shape[1]} control points but the model expects n = {n_control}")
    return desc


def orient_descriptors(desc) -> np.ndarray:
    """Each avatar in its own principal frame, control points ordered along its longest axis.

    A descriptor is read as a vector, so the VAE can only learn shapes if a slot and an axis mean
    the same thing across grains. Scanned grains lie in arbitrary orientations; averaged over
    orientations, control points collapse to the centre and the decoder learns spheres (measured:
    clones of the 24-grain default set had sphericity 0.999 against the parents' 0.92). So each
    avatar is rotated about its control points' centroid (weights k^(3/2), the spheres' volumes)
    onto its principal axes, largest spread along x, each axis signed so the weighted third moment
    is >= 0, and a proper rotation (det = +1). The solid is unchanged up to that rigid motion.

    Parameters
    ----------
    desc : ndarray of shape (N, n, 4)
        (k, x, y, z) per control point.

    Returns
    -------
    ndarray of shape (N, n, 4)
    """
    desc = np.asarray(desc, dtype=np.float64)
    k = desc[..., 0]
    y = centers_in_principal_frame(k, desc[..., 1:])
    w = np.clip(k, 0.0, None) ** 1.5
    sign = np.sign(np.einsum("ni,nij->nj", w, y**3))
    sign[sign == 0] = 1.0
    # flipping one axis makes the rotation improper: the third axis's sign keeps det = +1
    sign[:, 2] *= np.prod(sign, axis=1)
    y = y * sign[:, None, :]
    out = np.concatenate([k[..., None], y], axis=-1)
    # slots ordered along the long axis: slot i sits in the same region of every grain, so that
    # the decoder's slot-wise blend of neighbouring grains is an intermediate grain, not a ball
    order = np.argsort(y[..., 0], axis=1, kind="stable")
    return np.take_along_axis(out, order[..., None], axis=1)




def principal_aspects(desc) -> np.ndarray:
    """The aspect ratios of descriptors (N, n, 4): (log(s_2 / s_1), log(s_3 / s_1)), shape (N, 2).

    s_1 ≥ s_2 ≥ s_3 are the spreads of the control points along their principal axes (square
    roots of the eigenvalues of their covariance, weights k^(3/2), the spheres' volumes, as in
    `orient_descriptors`): the grain's elongation and flatness as its descriptor holds them,
    the same under any rotation, permutation or size. The conditional style-learner
    (``train.condition=aspect``) reads them beside z.
    """
    desc = np.asarray(desc, dtype=np.float64)
    _, cov = control_point_spread(desc[..., 0], desc[..., 1:])
    s = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, ::-1], 1e-300))
    return np.log(s[:, 1:] / s[:, :1])


def aspects_and_sphericity(desc) -> np.ndarray:
    """The aspect ratios (`principal_aspects`) and logit φ of descriptors (N, n, 4), shape (N, 3).

    φ is the avatar's sphericity as the evaluate stage measures it (`mbgen.features.sphericities`,
    mesh resolution 48). Why a third condition: the decoder's blends of parents come out rounder
    and more uniform in φ than the parents (with the draw of before d092d8b, ottawa_100's clones φ
    mean +1.6 %, std −7.5 % over 3 seeds, ottawa_290's +1.7 / −13.9 %, experiments/paper_datasets), and φ is what a DEM grain's
    friction depends on; given its φ the decoder has no roundness to average away. Logit, so that
    a normal fitted to it never draws φ outside (0, 1).
    """
    from mbgen.features import sphericities

    desc = np.asarray(desc, dtype=np.float64)
    phi = np.clip(sphericities(desc), 1e-6, 1.0 - 1e-6)
    return np.concatenate([principal_aspects(desc), np.log(phi / (1.0 - phi))[:, None]], axis=1)


# the conditions a conditional style-learner can read beside z: name -> descriptors (N, n, 4) -> (N, C);
# the names are the settings' (one list, which the jax-free config checks read)
CONDITIONS = dict(zip(CONDITION_NAMES, (None, principal_aspects, aspects_and_sphericity), strict=True))


def random_rotations(key: jax.Array, count: int) -> jax.Array:
    """`count` rotation matrices drawn uniformly from SO(3), shape (count, 3, 3).

    A normalised 4-D Gaussian is a uniform unit quaternion (Shoemake 1992), so no rejection is needed.
    """
    q = jax.random.normal(key, (count, 4))
    w, x, y, z = jnp.moveaxis(q / jnp.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def rotate_descriptors(desc, rotations):
    """Rotate control-point centres about the origin: desc (..., n, 4), rotations (..., 3, 3)."""
    desc = jnp.asarray(desc)
    centers = jnp.einsum("...ij,...nj->...ni", rotations, desc[..., 1:])
    return jnp.concatenate([desc[..., :1], centers], axis=-1)


def augment_rotations(desc, key: jax.Array, rotations: int) -> np.ndarray:
    """Each avatar plus `rotations` randomly rotated copies: (N, n, 4) → (N (R + 1), n, 4).

    R = 9 gives the paper's ×10 data (§3.1). The originals come first, then copy r of every
    avatar for r = 1 … R.
    """
    desc = np.asarray(desc, dtype=np.float32)
    if rotations < 0:
        raise ValueError(f"train.augment.rotations must be >= 0, got {rotations}")
    if rotations == 0:
        return desc
    N = len(desc)
    rot = random_rotations(key, N * rotations).reshape(rotations, N, 3, 3)
    copies = rotate_descriptors(jnp.broadcast_to(desc, (rotations, *desc.shape)), rot)
    return np.concatenate([desc, np.asarray(copies).reshape(-1, *desc.shape[1:])])


def augment_stretches(desc, key: jax.Array, copies: int, sigma: float) -> np.ndarray:
    """Each avatar (given in its principal frame, `orient_descriptors`, as `build_trainer` gives them: the
    axes stretched are the frame's) plus `copies` copies stretched along its principal axes: (N, n, 4) →
    (N (S + 1), n, 4), the originals first, then copy s of every avatar for s = 1 … S, each put back in
    its principal frame; the originals alone when S or σ is 0.

    Copy s of avatar i has its centres scaled by exp(σ (e − mean e)) per axis, e ~ N(0, I₃): a
    volume-keeping stretch (the three factors multiply to 1) with the weights k unchanged, so its reach
    (`reach`) is the parent's and its aspect ratios move by about σ √2 in log. Unlike the rotations this
    changes the solid: the spheres keep their radii while their centres move apart along a lengthened
    axis and together along a shortened one, so it is not exactly the parent stretched. Why: a decoder
    read with aspect ratios (``train.condition=aspect``) sees each parent at one aspect only and learns
    to follow the aspects it is given with a gain below 1 (experiments/clone_spread); stretched copies
    show it the same grain at several.
    """
    desc = np.asarray(desc, dtype=np.float64)
    if copies < 0:
        raise ValueError(f"train.augment.stretches must be >= 0, got {copies}")
    if not (sigma >= 0 and np.isfinite(sigma)):
        raise ValueError(f"train.augment.stretch must be finite and >= 0, got {sigma}")
    if copies == 0 or sigma == 0:
        return desc.astype(np.float32)
    e = np.asarray(jax.random.normal(key, (copies, len(desc), 1, 3)), dtype=np.float64)
    scale = np.exp(sigma * (e - e.mean(axis=-1, keepdims=True)))
    stretched = np.broadcast_to(desc, (copies, *desc.shape)).copy()
    stretched[..., 1:] *= scale
    stretched = orient_descriptors(stretched.reshape(-1, *desc.shape[1:]))
    return np.concatenate([desc, stretched]).astype(np.float32)


def shuffle_control_points(key: jax.Array, desc):
    """A fresh random permutation of the control points of every avatar in desc (B, n, 4)."""
    keys = jax.random.split(key, desc.shape[0])
    return jax.vmap(lambda k, x: jax.random.permutation(k, x, axis=0))(keys, desc)


@dataclasses.dataclass(frozen=True)
class Standardizer:
    """The model's input normalisation, fitted on the training set and saved with the model.

    Two steps, both undone on decoding:

    * size (``size="factored"``): each avatar is divided by its reach r = sqrt(Σ k) (the radius
      of the one sphere of the same total weight: positions / r, k / r², so the solid shrinks by
      r and keeps its shape), and log r is modelled apart as a normal distribution fitted to the
      parents. The VAE then learns shape only. ``size="joint"`` keeps physical descriptors (the
      paper's input). Why factored: a decoder answers a prior sample with a blend of several
      parents, and blends shrink every feature's spread; size is the feature that spreads most
      (the stones' volumes vary ±67 %) and is nearly independent of shape (|corr(log V, φ, C, CSF,
      D_ns)| ≤ 0.27 on the stones, ≤ 0.09 on Ottawa-100), so drawing it from its own fitted
      distribution keeps the size spread that blending loses (experiments/vae_size).
    * slots (``slots="matched"``): the control points of each avatar are put in the order (and
      the principal axes in the signs, of the four proper flips) that best matches a template
      fitted to the parents (`match_slots`), so that slot i is the same region of every grain.
      ``slots="sorted"`` keeps `orient_descriptors`' order along the long axis.
    * condition (``condition="aspect"``): each avatar's aspect ratios (`principal_aspects`) are
      given to the decoder beside z (a conditional VAE) and modelled apart as a normal
      distribution fitted to the parents, from which each clone's are drawn — as size is with
      ``size="factored"``. Why: a prior sample decodes to a blend of parents, and blends lose the
      spread of the global shape (flat and round stones blend to middling ones); given its
      aspects, the decoder has no flatness or elongation to average away. ``"none"``: the
      paper's unconditional VAE.
    * x ↦ (x − mean) / std on the flattened (unit-size, matched) descriptors of shape (…, 4n).

    Parameters
    ----------
    mean, std : ndarray of shape (4n,)
    mode : {"channel", "feature"}
        "channel": one mean/std per (k, x, y, z) channel pooled over control points, which is the
        same under every permutation of the points (needed when shuffling); "feature": one per
        input position.
    size : {"factored", "joint"}
    log_reach : (mean, std) of log r over the parents (factored; (0, 0) for joint)
    slots : {"matched", "sorted"}
    template : ndarray of shape (n, 3), the matched slots' mean positions at unit reach (matched);
        (n, 4) with their mean weighted radius slot_radius·√k when slot_radius > 0
    slot_radius : float
        `match_slots`' radius_weight (0: slots matched by position only)
    inactive : {"keep", "park"}
        What the model sees of control points with k <= 0 (`park_inactive`): "keep" their
        positions as serialized; "park" each at its avatar's nearest active point.
    condition : {"none", "aspect", "aspect_sphericity"}
    cond_mean, cond_cov : ndarray of shape (C,), (C, C)
        Mean and covariance of the parents' conditions (aspect; None for none). The decoder
        reads them standardised, (c − mean) / sqrt(diag cov).
    """

    mean: np.ndarray
    std: np.ndarray
    mode: str = "channel"
    size: str = "joint"
    log_reach: tuple[float, float] = (0.0, 0.0)
    slots: str = "sorted"
    template: np.ndarray | None = None
    slot_radius: float = 0.0
    condition: str = "none"
    cond_mean: np.ndarray | None = None
    cond_cov: np.ndarray | None = None
    inactive: str = "keep"

    @classmethod
    def fit(cls, desc, *, mode: str = "channel", size: str = "joint", slots: str = "sorted", slot_radius: float = 0.0,
            condition: str = "none", inactive: str = "keep", eps: float = 1e-8, raw_conditions=None) -> "Standardizer":
        """Fit on oriented (`orient_descriptors`) training descriptors of shape (N, n, 4) at physical size.

        `raw_conditions`: the descriptors' conditions `CONDITIONS[condition](desc)` (N, C), when the
        caller has them already (``aspect_sphericity`` meshes every avatar); computed here otherwise."""
        if inactive not in INACTIVE:
            raise ValueError(f"train.inactive must be one of {list(INACTIVE)}, got '{inactive}'")
        if size not in ("factored", "joint"):
            raise ValueError(f"train.size must be 'factored' or 'joint', got '{size}'")
        if slots not in ("matched", "sorted"):
            raise ValueError(f"train.slots must be 'matched' or 'sorted', got '{slots}'")
        if condition not in CONDITIONS:
            raise ValueError(f"train.condition must be one of {sorted(CONDITIONS)}, got '{condition}'")
        desc = np.asarray(desc, dtype=np.float64)
        log_reach, template, cond_mean, cond_cov = (0.0, 0.0), None, None, None
        if condition != "none":
            c = CONDITIONS[condition](desc) if raw_conditions is None else np.asarray(raw_conditions, np.float64)
            # maximum likelihood (ddof 0), as the reach: rotated copies repeat a parent's aspects
            cond_mean, cond_cov = c.mean(axis=0), np.atleast_2d(np.cov(c, rowvar=False, ddof=0))
        if size == "factored":
            r = reach(desc[..., 0])
            # maximum-likelihood fit (ddof 0): rotated copies of a parent repeat its reach and leave it unchanged
            log_r = np.log(r)
            log_reach = (float(log_r.mean()), float(log_r.std()))
            desc = scale_avatars(desc, 1.0 / r)
        if inactive == "park":
            desc = park_inactive(desc)
        # what `prepare` does with a fitted template; here the template itself is fitted
        if slots == "matched":
            desc, template = match_slots(desc, radius_weight=slot_radius)
        N, n, _ = desc.shape
        if mode == "channel":
            mean = np.tile(desc.mean(axis=(0, 1)), n)
            std = np.tile(desc.std(axis=(0, 1)), n)
        elif mode == "feature":
            flat = desc.reshape(N, -1)
            mean, std = flat.mean(axis=0), flat.std(axis=0)
        else:
            raise ValueError(f"train.standardize must be 'channel' or 'feature', got '{mode}'")
        # a constant input (e.g. every k equal) carries no information; std 1 keeps it finite
        std = np.where(std > eps, std, 1.0)
        return cls(mean.astype(np.float32), std.astype(np.float32), mode, size, log_reach, slots, template,
                   float(slot_radius) if slots == "matched" else 0.0, condition, cond_mean, cond_cov, inactive)

    @property
    def condition_dim(self) -> int:
        """Size of the decoder's condition vector (0: unconditional)."""
        return 0 if self.condition == "none" else len(self.cond_mean)

    def conditions(self, desc, raw=None) -> np.ndarray:
        """Descriptors (N, n, 4), any frame, order or size → the decoder's standardised conditions (N, C).

        `raw`: their unstandardised conditions `CONDITIONS[self.condition](desc)`, if already computed."""
        if self.condition == "none":
            return np.zeros((len(desc), 0), np.float32)
        c = CONDITIONS[self.condition](desc) if raw is None else np.asarray(raw, np.float64)
        return ((c - self.cond_mean) / self._cond_scale()).astype(np.float32)

    def sample_conditions(self, key: jax.Array, count: int) -> np.ndarray:
        """Standardised conditions (count, C) drawn from the parents' fitted normal; (count, 0) if unconditional."""
        if self.condition == "none":
            return np.zeros((int(count), 0), np.float32)
        scale = self._cond_scale()
        corr = self.cond_cov / np.outer(scale, scale)
        # a (near-)singular covariance (e.g. every parent with the same aspects) still factors
        chol = np.linalg.cholesky(corr + 1e-9 * np.eye(len(corr)))
        eps = np.asarray(jax.random.normal(key, (int(count), len(scale))), dtype=np.float64)
        return (eps @ chol.T).astype(np.float32)

    def _cond_scale(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cond_cov), 1e-12))

    def parents(self, desc) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Descriptors (N, n, 4) in any frame → as the model sees them, what the train stage saves
        beside their latents: (`prepare` of their principal frame, their reaches (N,), their
        standardised conditions (N, C))."""
        prepared, r = self.prepare(orient_descriptors(desc))
        return prepared, r, self.conditions(desc)

    def prepare(self, desc) -> tuple[np.ndarray, np.ndarray]:
        """Canonical descriptors (N, n, 4) → (the model's input: unit reach if factored, slots
        matched if matched, still unstandardised; reaches (N,), ones for joint)."""
        desc = np.asarray(desc, dtype=np.float64)
        r = np.ones(len(desc))
        if self.size == "factored":
            r = reach(desc[..., 0])
            desc = scale_avatars(desc, 1.0 / r)
        if self.inactive == "park":
            desc = park_inactive(desc)
        if self.slots == "matched":
            desc, _ = match_slots(desc, self.template, radius_weight=self.slot_radius)
        return desc, r

    def sample_reach(self, key: jax.Array, count: int) -> np.ndarray:
        """Reaches (count,) drawn from the fitted log-normal (factored); ones for joint."""
        if self.size == "joint":
            return np.ones(int(count))
        m, s = self.log_reach
        return np.exp(m + s * np.asarray(jax.random.normal(key, (int(count),)), dtype=np.float64))

    def transform(self, x):
        return (x - self.mean) / self.std

    def inverse(self, x):
        return x * self.std + self.mean

    def save(self, path) -> Path:
        path = Path(path)

        def write(tmp):
            with open(tmp, "wb") as fh:
                np.savez(fh, mean=self.mean, std=self.std, mode=np.array(self.mode), size=np.array(self.size),
                         log_reach=np.asarray(self.log_reach, dtype=np.float64), slots=np.array(self.slots),
                         template=np.zeros((0, 3)) if self.template is None else self.template,
                         slot_radius=np.float64(self.slot_radius), condition=np.array(self.condition),
                         cond_mean=np.zeros(0) if self.cond_mean is None else self.cond_mean,
                         cond_cov=np.zeros((0, 0)) if self.cond_cov is None else self.cond_cov,
                         inactive=np.array(self.inactive))

        atomic_write(path, write)
        return path

    @classmethod
    def load(cls, path) -> "Standardizer":
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no standardisation file")
        with np.load(path, allow_pickle=False) as z:
            missing = [key for key in ("mean", "std", "mode") if key not in z.files]
            if missing:
                raise ValueError(f"{path}: standardisation file lacks {missing}")
            # files written before size factoring and slot matching hold physical-size, sorted models
            size = str(z["size"]) if "size" in z.files else "joint"
            log_reach = tuple(float(v) for v in z["log_reach"]) if "log_reach" in z.files else (0.0, 0.0)
            slots = str(z["slots"]) if "slots" in z.files else "sorted"
            template = z["template"] if slots == "matched" else None
            slot_radius = float(z["slot_radius"]) if "slot_radius" in z.files else 0.0
            if slots == "matched" and (template.ndim != 2 or 4 * len(template) != z["mean"].shape[0]
                                       or template.shape[1] != (3 if slot_radius == 0 else 4)):
                raise ValueError(f"{path}: slot template of shape {template.shape} does not fit inputs of size "
                                 f"{z['mean'].shape[0]} with slot_radius {slot_radius}")
            condition = str(z["condition"]) if "condition" in z.files else "none"
            if condition not in CONDITIONS:
                raise ValueError(f"{path}: unknown condition '{condition}' (known: {sorted(CONDITIONS)})")
            cond_mean = z["cond_mean"] if condition != "none" else None
            cond_cov = z["cond_cov"] if condition != "none" else None
            if condition != "none" and (cond_mean.ndim != 1 or cond_cov.shape != (len(cond_mean),) * 2 or not len(cond_mean)):
                raise ValueError(f"{path}: condition statistics of shapes {cond_mean.shape}, {cond_cov.shape} do not fit")
            # files written before train.inactive kept the serialized positions
            inactive = str(z["inactive"]) if "inactive" in z.files else "keep"
            if inactive not in INACTIVE:
                raise ValueError(f"{path}: unknown inactive '{inactive}' (known: {list(INACTIVE)})")
            return cls(z["mean"], z["std"], str(z["mode"]), size, log_reach, slots, template, slot_radius, condition,
                       cond_mean, cond_cov, inactive)

    def to_json(self) -> str:
        return json.dumps({"mode": self.mode, "size": self.size, "log_reach": list(self.log_reach), "slots": self.slots,
                           "slot_radius": self.slot_radius, "condition": self.condition, "inactive": self.inactive,
                           "cond_mean": None if self.cond_mean is None else self.cond_mean.tolist(),
                           "mean": self.mean.tolist(), "std": self.std.tolist()})


def park_inactive(desc) -> np.ndarray:
    """Each control point with k <= 0 moved onto the centre of its avatar's nearest active point (k > 0).

    A point of weight 0 adds nothing to the field, so the solid is unchanged, but its position is
    still a target the decoder learns; as serialized it may lie anywhere, out past the surface.
    The decoder's linear output never gives exactly 0 for it (on cobble_20 every one of the 56
    inactive slots of the 20 parents decoded with 0.3-0.9 % of the reach's weight, 6,000 steps,
    experiments/small_data), and a small positive weight out there is a detached speck that the
    validity check rightly rejects. Parked on an active point's centre, which lies inside the
    solid, such a residual weight sits inside the grain. Avatars with no active point are left
    as they are.

    Parameters
    ----------
    desc : ndarray of shape (N, n, 4)

    Returns
    -------
    ndarray of shape (N, n, 4), float64: the same solids
    """
    desc = np.array(desc, dtype=np.float64, copy=True)
    k, c = desc[..., 0], desc[..., 1:]
    for i in range(len(desc)):
        on, off = np.flatnonzero(k[i] > 0), np.flatnonzero(k[i] <= 0)
        if not len(on) or not len(off):
            continue
        d2 = ((c[i][off][:, None, :] - c[i][on][None, :, :]) ** 2).sum(axis=-1)
        c[i, off] = c[i, on[d2.argmin(axis=1)]]
    return desc


def _match_one(y, template):
    """Best of the four flips and the slot assignment of y (n, 3 or 4) to template (same shape): (cost, flip, order).

    Columns after the three coordinates (the weighted radius of `match_slots`) do not flip.
    """
    from scipy.optimize import linear_sum_assignment

    best = None
    for flip in PRINCIPAL_FLIPS:
        sign = np.concatenate([flip, np.ones(y.shape[1] - 3)])
        cost = np.sum((y[:, None, :] * sign - template[None]) ** 2, axis=-1)
        rows, cols = linear_sum_assignment(cost)
        total = float(cost[rows, cols].sum())
        if best is None or total < best[0]:
            order = np.empty(len(cols), int)
            order[cols] = rows  # template slot j takes control point order[j]
            best = (total, flip, order)
    return best


def match_slots(desc, template=None, *, radius_weight: float = 0.0, rounds: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Put every avatar's control points in the slots of a common template (Hungarian matching).

    The VAE reads a descriptor as a vector, so its blend of two grains is slot by slot; when
    slot i is one region in one grain and another region in the next, the blend is a lump
    (measured on the stones, 20,000 steps: clones' CSF, D_ns and sphericity spread 0.54-0.60 of
    the parents' with slots sorted along the long axis, 0.72-0.81 with matched slots,
    experiments/vae_size/ablation.md). Each avatar (already in
    its principal frame, e.g. at unit reach) gets the one of the four proper axis flips and the
    assignment of its points to the template's that minimise the summed squared distance
    (`scipy.optimize.linear_sum_assignment`, exact). With ``radius_weight`` w > 0 a control point
    is matched as a sphere: the point (x, y, z, w·√k), √k being the radius of its blob alone, so
    small bump spheres pair with small ones and large core spheres with large ones. Without a
    template, one is fitted: start from the first avatar, match all, take the mean of the matched
    points, repeat until the assignments stop changing (at most `rounds` times) — the
    generalised-Procrustes scheme with correspondences unknown.

    Parameters
    ----------
    desc : ndarray of shape (N, n, 4)
    template : ndarray of shape (n, 3) for w = 0, (n, 4) (positions and w·√k) otherwise, optional
    radius_weight : float
        w; a given template must have been fitted with the same w.

    Returns
    -------
    matched : ndarray of shape (N, n, 4) — the same solids (a proper rotation and a permutation)
    template : ndarray of shape (n, 3) for w = 0, (n, 4) otherwise
    """
    desc = np.asarray(desc, dtype=np.float64)
    fit = template is None
    w = float(radius_weight)
    if w < 0:
        raise ValueError(f"match_slots: radius_weight must be >= 0, got {radius_weight}")

    def points(d):
        # (n, 3) positions, or (n, 4) with the weighted blob radius w·√k (k < 0, an anomaly, as 0)
        return d[:, 1:] if w == 0 else np.concatenate([d[:, 1:], w * np.sqrt(np.maximum(d[:, :1], 0.0))], axis=1)

    template = points(desc[0]).copy() if fit else np.asarray(template, dtype=np.float64)
    if template.shape != (desc.shape[1], 3 if w == 0 else 4):
        raise ValueError(f"match_slots: template of shape {template.shape} for avatars of {desc.shape[1]} control points "
                         f"with radius_weight {w} (expected ({desc.shape[1]}, {3 if w == 0 else 4}))")

    def matched(template):
        picks = [_match_one(points(d), template) for d in desc]
        out = np.stack([np.concatenate([d[o, :1], d[o, 1:] * f], axis=1) for d, (_, f, o) in zip(desc, picks)])
        return out, np.stack([o for _, _, o in picks])

    previous = None
    for _ in range(rounds if fit else 0):
        out, orders = matched(template)
        if previous is not None and np.array_equal(orders, previous):
            break
        previous, template = orders, np.mean([points(d) for d in out], axis=0)
    # the avatars as matched to the template that is returned (what encoding new avatars uses)
    return matched(template)[0], template


def sample_batch(key: jax.Array, data, batch_size: int, *, shuffle: bool, mean, std, cond=None):
    """Draw a standardised batch (batch_size, 4n) from `data` (M, n, 4), with replacement.

    With `cond` (M, C), the same rows' conditions come too: returns (batch, conditions).
    Pure JAX, so it runs inside the scanned training loop without leaving the device.
    """
    x, c, _ = sample_batch_rows(key, data, batch_size, shuffle=shuffle, mean=mean, std=std, cond=cond)
    return x if cond is None else (x, c)


def sample_batch_rows(key: jax.Array, data, batch_size: int, *, shuffle: bool, mean, std, cond=None):
    """`sample_batch`, also returning the rows of `data` drawn: (batch, conditions or None, rows (batch_size,))."""
    k_idx, k_perm = jax.random.split(key)
    idx = jax.random.randint(k_idx, (batch_size,), 0, data.shape[0])
    x = data[idx]
    if shuffle:
        x = shuffle_control_points(k_perm, x)
    x = (x.reshape(batch_size, -1) - mean) / std
    return x, None if cond is None else cond[idx], idx
