"""mbgen: metaball avatars of soil grains, a VAE that learns their style, and new grains from it.

The public API is re-exported here by name; importing mbgen has no side effects.
"""

from mbgen.io.export import export_avatars, read_metaball_file
from mbgen.io.grains import Grain, GrainSet, load_grains
from mbgen.metaball import AvatarSet, Metaball, field, field_gradient, mesh_metaball

__all__ = [
    "AvatarSet",
    "Grain",
    "GrainSet",
    "Metaball",
    "export_avatars",
    "field",
    "field_gradient",
    "load_grains",
    "mesh_metaball",
    "read_metaball_file",
]
__version__ = "0.1.0"
