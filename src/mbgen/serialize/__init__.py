"""Serialize: grain surface points -> metaball avatar (Metaball-Imaging, paper Appendix A).

hull.py (subsampling, centring, inside tests), kernel.py (batched fitness and losses), ga.py,
gradient.py (GS + anomaly cleaning), init.py (interior seed), nlopt_fit.py, metrics.py, fit.py
(`fit_metaball`, `fit_grains`, the registry of global optimizers). The stage is mbgen.stages.serialize.
"""
