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
    "shape_features",
    "shape_features_many",
]
__version__ = "0.1.0"
