"""mbgen: metaball avatars of soil grains, a VAE that learns their style, and new grains from it.

The public API is re-exported here by name; importing mbgen has no side effects.
"""

from mbgen.features import FEATURES, shape_features, shape_features_many
from mbgen.io.export import export_avatars, read_metaball_file
from mbgen.io.grains import Grain, GrainSet, load_grains
from mbgen.metaball import AvatarSet, Metaball, field, field_gradient, mesh_metaball
from mbgen.prior import PriorCheck, check_prior
from mbgen.segment.steps import segment_volume
from mbgen.synth.grains import make_grains

# imported on first use, so `import mbgen` does not pull in Flax/Optax, pandas or NLopt
_LAZY = {
    "VAE": "mbgen.vae.models",
    "VAEConfig": "mbgen.vae.models",
    "TrainConfig": "mbgen.vae.train",
    "fit_vae": ("mbgen.vae.train", "fit"),
    "load_model": "mbgen.vae.train",
    "save_model": "mbgen.vae.train",
    "Standardizer": "mbgen.vae.data",
    "check_solids": "mbgen.generate",
    "targeted_generation": "mbgen.generate",
    "compare_populations": "mbgen.compare",
    "gaussian_baseline": "mbgen.compare",
    "jitter_baseline": "mbgen.compare",
    "novelty": "mbgen.compare",
    "fit_metaball": "mbgen.serialize.fit",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        target = _LAZY[name]
        mod, attr = target if isinstance(target, tuple) else (target, name)
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'mbgen' has no attribute '{name}'")


__all__ = [
    "AvatarSet",
    "FEATURES",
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
    "shape_features",
    "shape_features_many",
    *_LAZY,
]
__version__ = "0.1.0"
