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

from mbgen.metaball import AvatarSet, Metaball, _atomic_write, principal_frame

__all__ = [
    "as_descriptors",
    "random_rotations",
    "rotate_descriptors",
    "augment_rotations",
    "shuffle_control_points",
    "Standardizer",
    "sample_batch",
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


def canonical_descriptors(desc) -> np.ndarray:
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
    y = principal_frame(k, desc[..., 1:])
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


def shuffle_control_points(key: jax.Array, desc):
    """A fresh random permutation of the control points of every avatar in desc (B, n, 4)."""
    keys = jax.random.split(key, desc.shape[0])
    return jax.vmap(lambda k, x: jax.random.permutation(k, x, axis=0))(keys, desc)


@dataclasses.dataclass(frozen=True)
class Standardizer:
    """x ↦ (x − mean) / std on flattened descriptors of shape (…, 4n); fitted on the training set.

    Parameters
    ----------
    mean, std : ndarray of shape (4n,)
    mode : {"channel", "feature"}
        "channel": one mean/std per (k, x, y, z) channel pooled over control points, which is the
        same under every permutation of the points (needed when shuffling); "feature": one per
        input position.
    """

    mean: np.ndarray
    std: np.ndarray
    mode: str = "channel"

    @classmethod
    def fit(cls, desc, *, mode: str = "channel", eps: float = 1e-8) -> "Standardizer":
        """Fit on training descriptors of shape (N, n, 4)."""
        desc = np.asarray(desc, dtype=np.float64)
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
        return cls(mean.astype(np.float32), std.astype(np.float32), mode)

    def transform(self, x):
        return (x - self.mean) / self.std

    def inverse(self, x):
        return x * self.std + self.mean

    def save(self, path) -> Path:
        path = Path(path)

        def write(tmp):
            with open(tmp, "wb") as fh:
                np.savez(fh, mean=self.mean, std=self.std, mode=np.array(self.mode))

        _atomic_write(path, write)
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
            return cls(z["mean"], z["std"], str(z["mode"]))

    def to_json(self) -> str:
        return json.dumps({"mode": self.mode, "mean": self.mean.tolist(), "std": self.std.tolist()})


def sample_batch(key: jax.Array, data, batch_size: int, *, shuffle: bool, mean, std):
    """Draw a standardised batch (batch_size, 4n) from `data` (M, n, 4), with replacement.

    Pure JAX, so it runs inside the scanned training loop without leaving the device.
    """
    k_idx, k_perm = jax.random.split(key)
    idx = jax.random.randint(k_idx, (batch_size,), 0, data.shape[0])
    x = data[idx]
    if shuffle:
        x = shuffle_control_points(k_perm, x)
    return (x.reshape(batch_size, -1) - mean) / std
