"""Synthetic grains and XRCT-like volumes (deterministic for a seed)."""

from mbgen.synth.grains import POPULATIONS, make_grain, make_grains, population_params

__all__ = ["POPULATIONS", "make_grain", "make_grains", "population_params"]
