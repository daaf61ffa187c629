"""mbgen: metaball avatars of soil grains, a VAE that learns their style, and new grains from it.

The public API is re-exported here by name; importing mbgen has no side effects.
"""

from mbgen.io.export import export_avatars, read_metaball_file
from mbgen.io.grains import Grain, GrainSet, load_grains
from mbgen.metaball import AvatarSet, Metaball, field, field_gradient, mesh_metaball
from mbgen.prior import PriorCheck, check_prior
from mbgen.segment.steps import segment_volume
from mbgen.synth.grains import make_grains

__all__ = [
    "AvatarSet",
    "Grain",
    "GrainSet",
    "Metaball",
    "PriorCheck",
    "check_prior",
    "export_avatars",
    "field",
    "field_gradient",
    "load_grains",
    "make_grains",
    "mesh_metaball",
    "read_metaball_file",
    "segment_volume",
]
__version__ = "0.1.0"
