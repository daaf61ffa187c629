"""mbgen: metaball avatars of soil grains, a VAE that learns their style, and new grains from it.

The public API is re-exported here by name; importing mbgen has no side effects.
"""

from mbgen.metaball import AvatarSet, Metaball, field, field_gradient, mesh_metaball
from mbgen.prior import PriorCheck, check_prior

__all__ = ["AvatarSet", "Metaball", "PriorCheck", "check_prior", "field", "field_gradient", "mesh_metaball"]
__version__ = "0.1.0"
