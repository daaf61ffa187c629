"""The avatars every export test writes: a sphere, a two-point blob and a random 6-point blob."""

import numpy as np

from mbgen import AvatarSet


def three_avatars(names=("sphere", "pair", "blob"), **kwargs) -> AvatarSet:
    """A sphere (one point, k = 1, scale 2: radius 2 mm), a two-point blob and a random 6-point
    blob, in mm; `kwargs` go to AvatarSet (translation, ...)."""
    rng = np.random.default_rng(3)
    n = 6
    k = np.zeros((3, n))
    c = np.zeros((3, n, 3))
    k[0, 0] = 1.0
    k[1, :2] = [1.0, 0.5]
    c[1, 1] = [1.1, 0.0, 0.0]
    k[2] = rng.uniform(0.1, 0.4, n)
    c[2] = rng.normal(0.0, 0.4, (n, 3))
    return AvatarSet(k=k, centers=c, names=list(names), units="mm", scale=[2.0, 1.0, 1.0], **kwargs)
