"""The pipeline's stages, one module each, in the order of the data: segment, serialize, train,
generate, then evaluate, prior_check and export.

Each module holds only ``run(cfg, ctx) -> dict[str, float]``: the typed config
(`mbgen.config.AppConfig`) in, library calls with plain arguments, files out into
``ctx.stage_dir``. `mbgen.pipeline.STAGES` names them; they are imported only when they run.
"""
