"""mbgen: metaball avatars of soil grains, a VAE that learns their style, and new grains from it.

The public API is re-exported here by name; importing mbgen has no side effects.
"""

from mbgen.features import FEATURES, shape_features, shape_features_many
from mbgen.metaball import AvatarSet, Metaball, field, field_gradient, mesh_metaball

__all__ = [
    "AvatarSet",
    "FEATURES",
    "Metaball",
    "field",
    "field_gradient",
    "mesh_metaball",
    "compare_populations",
    "gaussian_baseline",
    "jitter_baseline",
    "novelty",
    "shape_features",
    "shape_features_many",
]

# names whose modules import pandas/scipy: loaded on first use, so `import mbgen` stays light
_LAZY = {name: "mbgen.compare" for name in ("compare_populations", "gaussian_baseline", "jitter_baseline", "novelty")}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mbgen' has no attribute {name!r}")
__version__ = "0.1.0"
