"""mbgen: metaball avatars of soil grains, a VAE that learns their style, and new grains from it.

The public API is re-exported here by name; importing mbgen has no side effects.
"""

# every name is imported on first use, so `import mbgen` (and so importing any of its modules, as
# the spawned feature workers do) pulls in no JAX, Flax, pandas or NLopt that the caller does not use
_LAZY = {
    "FEATURES": "mbgen.features",
    "shape_features": "mbgen.features",
    "shape_features_many": "mbgen.features",
    "export_avatars": "mbgen.io.export",
    "read_metaball_file": "mbgen.io.export",
    "Grain": "mbgen.io.grains",
    "GrainSet": "mbgen.io.grains",
    "load_grains": "mbgen.io.grains",
    "AvatarSet": "mbgen.metaball",
    "Metaball": "mbgen.metaball",
    "field": "mbgen.metaball",
    "field_gradient": "mbgen.metaball",
    "mesh_metaball": "mbgen.metaball",
    "PriorCheck": "mbgen.prior",
    "check_prior": "mbgen.prior",
    "segment_volume": "mbgen.segment.steps",
    "make_grains": "mbgen.synth.grains",
    "VAE": "mbgen.vae.models",
    "VAEConfig": "mbgen.vae.settings",
    "TrainConfig": "mbgen.vae.settings",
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


__all__ = sorted(_LAZY)
__version__ = "0.1.0"
