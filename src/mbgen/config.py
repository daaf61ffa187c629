"""The structured configs of mbgen (dataclasses in Hydra's ConfigStore) and the one `compose`.

Each config group of ``conf/`` has a dataclass here (or in the library module it configures:
`mbgen.vae.settings.VAEConfig` and `TrainConfig`) whose defaults are the shipped
YAML's. ``conf/config.yaml`` starts its defaults list from the registered schema
(``- base_config``), so a wrongly typed value fails when Hydra composes the config; `validate`
then checks the whole tree (unknown keys, including ones forced in with ``+``, and the value
checks of each dataclass's ``__post_init__``) and returns the typed `AppConfig` the stages read.

This module imports Hydra and omegaconf only inside functions, so library modules may import
the dataclasses.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from mbgen.vae.settings import INACTIVE, TrainConfig, VAEConfig, check_draw, check_prior_factors

__all__ = [
    "AppConfig",
    "SmallSetConfig",
    "for_parents",
    "small_set_overrides",
    "small_set_for_stage",
    "ConfigError",
    "CONF_DIR",
    "compose",
    "validate",
    "to_dict",
    "group_defaults",
    "register_schema",
]

CONF_DIR = Path(__file__).resolve().parent / "conf"
SCHEMA_NAME = "base_config"


class ConfigError(ValueError):
    """A config that does not fit the schema; the message names the key and the fix."""


def _check(ok: bool, key: str, message: str) -> None:
    if not ok:
        raise ValueError(f"{key} {message}")


def _one_of(value, key: str, allowed) -> None:
    _check(value in allowed, key, f"must be one of {', '.join(map(str, allowed))}; got {value!r}")


def _check_spread(value: float, key: str) -> None:
    """generate.select_spread, and small_set's value for it."""
    _check(value > 0 and math.isfinite(value), key, f"must be finite and > 0; got {value}")


# --------------------------------------------------------------------------------------------
# paths, data


@dataclass
class PathsConfig:
    """conf/paths/default.yaml: every path the project uses."""

    work_dir: str = "${hydra:runtime.cwd}"
    output_dir: str = "${paths.work_dir}/outputs"
    shared_data: str = "${oc.env:MBGEN_DATA,${paths.work_dir}/../shared/data}"


@dataclass
class SynthVolumeConfig:
    """conf/data/synth/<population>.yaml, `volume` block (mbgen.synth.volume.make_volume)."""

    shape: list[int] = field(default_factory=lambda: [128, 128, 128])
    voxel_size: float = 16.0
    tries: int = 12
    settle_steps: int = 50
    margin: int = 1
    supersample: int = 3
    background: float = 13800.0
    grain: float = 31800.0
    psf_sigma: float = 1.0
    noise_sigma: float = 2000.0
    dtype: str = "uint16"


@dataclass
class SynthConfig:
    """conf/data/synth/<population>.yaml: the generator knobs of mbgen.synth (defaults: ottawa)."""

    units: str = "um"
    diameter_mean: float = 503.0
    diameter_std: float = 51.0
    diameter_min: float = 250.0
    diameter_max: float = 700.0
    flatness_mean: float = 0.765
    flatness_std: float = 0.10
    elongation_mean: float = 0.785
    elongation_std: float = 0.115
    ratio_min: float = 0.35
    degree_min: int = 2
    degree_max: int = 14
    spectral_slope: float = 2.5
    roughness: float = 0.075
    roughness_log_std: float = 0.2
    lobe_probability: float = 0.10
    lobe_radius: list[float] = field(default_factory=lambda: [0.35, 0.55])
    lobe_offset: list[float] = field(default_factory=lambda: [0.75, 0.95])
    lobe_blend: float = 0.08
    dent_probability: float = 0.20
    dent_radius: list[float] = field(default_factory=lambda: [0.30, 0.50])
    dent_depth: list[float] = field(default_factory=lambda: [0.05, 0.15])
    resolution: int = 56
    table_rows: int = 48
    volume: SynthVolumeConfig = field(default_factory=SynthVolumeConfig)
    # rough: the rounded populations above (ottawa, cobble); rod | plate | shell: mbgen.synth.shapes,
    # whose knobs follow (None for the rough populations, which do not read them)
    shape: str = "rough"
    length_mean: Optional[float] = None
    length_std: Optional[float] = None
    length_min: Optional[float] = None
    length_max: Optional[float] = None
    aspect: Optional[list[float]] = None
    breadth: Optional[list[float]] = None
    thickness: Optional[list[float]] = None
    height: Optional[list[float]] = None
    wall: Optional[list[float]] = None
    style_probability: Optional[list[float]] = None
    holes: Optional[list[int]] = None
    hole_radius: Optional[list[float]] = None

    def __post_init__(self):
        _one_of(self.shape, "data.synth.shape", ("rough", "rod", "plate", "shell"))


@dataclass
class RawConfig:
    """Raw binary volumes: shape (planes, rows, columns), numpy dtype and byte order."""

    shape: Optional[list[int]] = None
    dtype: Optional[str] = None
    order: str = "C"

    def __post_init__(self):
        _one_of(self.order, "data.raw.order", ("C", "F"))


SOURCES = ("synthetic", "meshes", "clouds", "volume", "labels")


@dataclass
class DataConfig:
    """conf/data/<name>.yaml: which grains, where they are, their units."""

    name: str = "default"
    source: str = "synthetic"
    population: str = "ottawa"
    count: int = 24
    path: Optional[str] = None
    units: str = "um"
    voxel_size: float = 7.3
    raw: RawConfig = field(default_factory=RawConfig)
    min_voxels: int = 100
    max_points: int = 20000
    seed: int = 0
    # closed meshes of (some of) the grains, the ground truth for fit IoU
    truth_meshes: Optional[str] = None
    synth: SynthConfig = field(default_factory=SynthConfig)
    # multiplies every length read from files (mesh / cloud coordinates, voxel_size) to give `units`
    scale: float = 1.0
    # a grain file that cannot be read: stop ("fail") or leave it out, listed in segment/skipped.csv ("skip")
    on_error: str = "fail"
    # none | largest_component: a mesh with open or extra pieces keeps its largest closed piece
    repair: str = "none"

    def __post_init__(self):
        from mbgen.io.options import LENGTH_UNITS, ON_ERROR, REPAIRS

        _one_of(self.source, "data.source", SOURCES)
        _check(self.count >= 0, "data.count", f"must be >= 0; got {self.count}")
        _check(self.voxel_size > 0, "data.voxel_size", f"must be > 0; got {self.voxel_size}")
        _one_of(self.units, "data.units", LENGTH_UNITS)
        _check(self.scale > 0, "data.scale", f"must be > 0; got {self.scale}")
        _check(self.scale == 1.0 or self.source != "synthetic", "data.scale",
               f"applies to lengths read from files; synthetic grains are made in data.synth.units "
               f"({self.synth.units}); got {self.scale}")
        _one_of(self.on_error, "data.on_error", ON_ERROR)
        _one_of(self.repair, "data.repair", REPAIRS)


# --------------------------------------------------------------------------------------------
# segment, serializer


@dataclass
class SegmentConfig:
    """conf/segment/<name>.yaml: volume -> one mask per grain (mbgen.segment.steps.segment_volume)."""

    denoise: str = "gaussian"
    denoise_sigma: float = 1.0
    # "otsu" or a grey value
    threshold: Any = "otsu"
    fill_holes: bool = True
    min_speck_voxels: int = 64
    watershed: bool = True
    markers: str = "snow"
    # snow markers: cube window (voxels) in which a marker is a maximum
    peak_window: int = 5
    h: float = 60.0
    # None: the median SNOW marker depth
    min_distance: Optional[float] = None
    merge: bool = True
    merge_ratio: float = 0.8
    # never merge regions more than this many times as deep as each other (None: no guard)
    merge_depth_ratio: Optional[float] = 2.0
    # never merge across a cut whose mean depth is below this share of its saddle (a contact fused
    # at one spot; a cut through one grain is solid all across); None: no such test
    merge_cut_fill: Optional[float] = 0.15
    # join regions that are pieces by the fragment check to the neighbour they are cut from
    join_pieces: bool = True
    join_depth_ratio: float = 2.0
    # the join's deep solid: from min(fragment_depth, this × the neighbour's depth) (None: fragment_depth)
    join_relative_depth: Optional[float] = 0.6
    # split on the voxels brighter than this share of threshold → solid grey (0: the whole mask)
    split_level: float = 0.8
    fill_pores: bool = True
    fragment_depth: float = 3.0
    fragment_share_max: float = 0.05
    drop_fragments: bool = True
    drop_border: bool = True
    border_ratio: float = 0.6
    min_voxels: int = 100

    def __post_init__(self):
        _one_of(self.denoise, "segment.denoise", ("none", "gaussian", "median", "nl_means"))
        _one_of(self.markers, "segment.markers", ("snow", "h_maxima", "peak_local_max"))
        _check(self.min_distance is None or self.min_distance > 0, "segment.min_distance",
               f"must be > 0 or null (estimated from the volume); got {self.min_distance}")
        for key in ("merge_ratio", "border_ratio", "fragment_share_max", "join_depth_ratio"):
            _check(getattr(self, key) > 0, f"segment.{key}", f"must be > 0; got {getattr(self, key)}")
        for key in ("merge_depth_ratio", "join_relative_depth", "merge_cut_fill"):
            _check(getattr(self, key) is None or getattr(self, key) > 0, f"segment.{key}",
                   f"must be > 0 or null (no guard); got {getattr(self, key)}")
        _check(self.peak_window >= 1, "segment.peak_window", f"must be >= 1 voxel; got {self.peak_window}")
        _check(0 <= self.split_level < 1, "segment.split_level", f"must be in [0, 1); got {self.split_level}")
        _check(self.fragment_depth >= 0, "segment.fragment_depth", f"must be >= 0; got {self.fragment_depth}")
        if isinstance(self.threshold, str):
            _one_of(self.threshold, "segment.threshold", ("otsu",))
        else:
            _check(isinstance(self.threshold, (int, float)) and not isinstance(self.threshold, bool),
                   "segment.threshold", f"must be 'otsu' or a grey value; got {self.threshold!r}")


@dataclass
class OptimizerConfig:
    """serializer.optimizer: the global stage (a name of `mbgen.serialize.fit.GLOBAL_OPTIMIZERS`)."""

    name: str = "ga"
    algorithm: str = "GN_CRS2_LM"
    local: str = "LD_LBFGS"
    maxeval: int = 4000
    maxtime: float = 0.0
    polish: bool = False
    polish_maxeval: int = 200
    k_max_factor: float = 0.1

    def __post_init__(self):
        _check(self.maxeval >= 1, "serializer.optimizer.maxeval", f"must be >= 1; got {self.maxeval}")
        _check(self.maxtime >= 0, "serializer.optimizer.maxtime", f"must be >= 0 (0: no limit); got {self.maxtime}")
        _check(self.k_max_factor > 0, "serializer.optimizer.k_max_factor", f"must be > 0; got {self.k_max_factor}")


@dataclass
class GAConfig:
    """serializer.ga (mbgen.serialize.ga.GAParams)."""

    population: int = 16
    generations: int = 20
    c_m: float = 0.1
    c_c: float = 0.5
    sigma_x: float = 0.05
    sigma_k: float = 0.003
    k_init_max: float = 0.05
    chunk: int = 8

    def __post_init__(self):
        _check(self.population >= 2, "serializer.ga.population", f"must be >= 2; got {self.population}")
        _check(self.generations >= 0, "serializer.ga.generations", f"must be >= 0; got {self.generations}")
        _check(self.chunk >= 1, "serializer.ga.chunk", f"must be >= 1; got {self.chunk}")


@dataclass
class GSConfig:
    """serializer.gs (mbgen.serialize.gradient.GSParams)."""

    steps: int = 300
    lr: float = 0.003
    optimizer: str = "adam"
    loss: str = "radial"
    reduction: str = "mean"
    rounds: int = 3
    schedule: str = "cosine"
    offset: float = 0.0
    offset_weight: float = 1.0

    def __post_init__(self):
        _one_of(self.optimizer, "serializer.gs.optimizer", ("sgd", "adam"))
        _one_of(self.reduction, "serializer.gs.reduction", ("sum", "mean"))
        _one_of(self.schedule, "serializer.gs.schedule", ("constant", "cosine"))
        _check(self.steps >= 0, "serializer.gs.steps", f"must be >= 0; got {self.steps}")
        _check(self.rounds >= 0, "serializer.gs.rounds", f"must be >= 0; got {self.rounds}")


@dataclass
class OccupancyConfig:
    """serializer.occupancy (mbgen.serialize.occupancy.occupancy_params checks the values)."""

    enabled: bool = True
    steps: int = 300
    lr: float = 0.001
    temperature: float = 0.1
    samples: int = 32000
    batch: int = 4000
    band: float = 0.15
    far_fraction: float = 0.2
    neighbours: int = 8
    surface_weight: float = 0.0
    distance_weight: float = 0.0
    normal_weight: float = 0.0
    surface_batch: int = 500
    area_weight: float = 0.0
    area_width: float = 0.02
    area_batch: int = 2000


@dataclass
class FitMetricsConfig:
    """serializer.metrics: meshing and IoU grid of the fit report, its feature errors, and the
    reconstruction of clouds with no true solid (octree depth)."""

    resolution: int = 48
    iou_grid: int = 64
    features: bool = True
    reconstruct: bool = True
    reconstruct_depth: int = 8
    reconstruct_box: float = 1.5
    reconstruct_gap: float = 5.0
    flag_cloud_p95: float = 0.05
    flag_iou: float = 0.9


@dataclass
class SerializerConfig:
    """conf/serializer/<name>.yaml: grain -> metaball avatar (paper Appendix A)."""

    # control points: an int, or "auto" (grow from n_min, doubling, to n_max until the fit is
    # within `tolerance`; see mbgen.serialize.fit.fit_grains)
    n: Any = 40
    n_min: int = 20
    n_max: int = 160
    tolerance: float = 0.02
    m: int = 2000
    seed: int = 0
    calibrate: bool = True
    normalise: bool = True
    outlier_neighbours: int = 8
    outlier_std: float = 2.0
    hidden_views: int = 0
    hidden_gamma: float = 2.0
    hidden_gap: float = 0.01
    orient_normals: bool = True
    orient_neighbours: int = 10
    orient_agree: float = 0.5
    orient_inward_max: float = 0.1
    init: str = "interior"
    init_grid: int = 24
    init_edge_fraction: float = 0.0
    init_edge_depth: float = 0.2
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    ga: GAConfig = field(default_factory=GAConfig)
    gs: GSConfig = field(default_factory=GSConfig)
    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)
    metrics: FitMetricsConfig = field(default_factory=FitMetricsConfig)
    batch: int = 8
    workers: int = 1
    shard: int = 0
    num_shards: int = 1

    def __post_init__(self):
        if isinstance(self.n, str) and self.n.strip().lower() == "auto":
            self.n = "auto"
        else:
            _check(isinstance(self.n, int) and not isinstance(self.n, bool), "serializer.n",
                   f"must be a whole number >= 1 or 'auto'; got {self.n!r}")
            _check(self.n >= 1, "serializer.n", f"must be >= 1 (or 'auto'); got {self.n}")
        _check(self.n_min >= 1, "serializer.n_min", f"must be >= 1; got {self.n_min}")
        _check(self.n_max >= self.n_min, "serializer.n_max",
               f"(the cap of n=auto) must be >= serializer.n_min={self.n_min}; got {self.n_max}")
        _check(self.tolerance > 0, "serializer.tolerance", f"must be > 0 (a relative error, e.g. 0.02); got {self.tolerance}")
        _check(self.m >= 4, "serializer.m", f"must be >= 4 (hull points); got {self.m}")
        _check(self.hidden_views >= 0, "serializer.hidden_views", f"must be >= 0 (0: off); got {self.hidden_views}")
        _check(self.hidden_gamma > 0, "serializer.hidden_gamma", f"must be > 0; got {self.hidden_gamma}")
        _check(self.hidden_gap >= 0, "serializer.hidden_gap", f"must be >= 0 (a share of the cloud's length); got {self.hidden_gap}")
        _check(self.orient_neighbours >= 1, "serializer.orient_neighbours", f"must be >= 1; got {self.orient_neighbours}")
        _check(-1.0 < self.orient_agree < 1.0, "serializer.orient_agree",
               f"must be in (-1, 1) (a dot product of unit normals); got {self.orient_agree}")
        _check(0.0 <= self.orient_inward_max <= 1.0, "serializer.orient_inward_max",
               f"must be in [0, 1] (a share of the normals); got {self.orient_inward_max}")
        _one_of(self.init, "serializer.init", ("random", "interior"))
        _check(0.0 <= self.init_edge_fraction <= 1.0, "serializer.init_edge_fraction",
               f"must be in [0, 1] (share of n seeded at edges); got {self.init_edge_fraction}")
        _check(self.init_edge_depth > 0, "serializer.init_edge_depth",
               f"must be > 0 (fitting-frame length); got {self.init_edge_depth}")
        _check(self.num_shards >= 1 and 0 <= self.shard < self.num_shards, "serializer.shard",
               f"must satisfy 0 <= shard < num_shards; got shard={self.shard}, num_shards={self.num_shards}")


# --------------------------------------------------------------------------------------------
# generate, evaluate, prior_check


@dataclass
class ValidityConfig:
    """generate.validate: the validity check of each decoded solid."""

    resolution: int = 24
    coarse: int = 16
    fine: Optional[int] = 64
    max_pieces: Optional[int] = 1


@dataclass
class ArithmeticConfig:
    """generate.arithmetic: latent arithmetic (paper Figs. 4-6)."""

    enabled: bool = True
    noise_parent: int = 0
    noise_sigmas: list[float] = field(default_factory=lambda: [0.0, 0.25, 0.5, 1.0, 2.0])
    pair: list[int] = field(default_factory=lambda: [0, 1])
    alphas: list[float] = field(default_factory=lambda: [0.0, 0.25, 0.5, 0.75, 1.0])
    triple: list[int] = field(default_factory=lambda: [0, 1, 2])
    weights: list[float] = field(default_factory=lambda: [-1.0, -0.5, 0.0, 0.5, 1.0])

    def __post_init__(self):
        _check(len(self.pair) == 2, "generate.arithmetic.pair", f"must hold 2 parent indices; got {list(self.pair)}")
        _check(len(self.triple) == 3, "generate.arithmetic.triple", f"must hold 3 parent indices; got {list(self.triple)}")


@dataclass
class TargetedConfig:
    """generate.targeted: clones whose features lie in `ranges`."""

    enabled: bool = True
    # feature name -> [low, high]: a mapping whose keys are the user's choice
    ranges: Any = field(default_factory=lambda: {"sphericity": [0.9, 1.0]})
    count: int = 20
    max_candidates: int = 400
    batch: int = 100
    strength: float = 1.0
    quantile: float = 0.25
    strip: int = 6


# generate.select: matched (default), `mbgen.generate.select_matched`; none, the first `count` clones kept
SELECTIONS = ("none", "matched")


@dataclass
class GenerateConfig:
    """conf/generate/default.yaml: generating clones (paper §2.3, §3.4)."""

    count: int = 1000
    seed: int = 0
    max_draws: int = 10000
    batch: int = 1000
    prior: str = "aggregate"
    prior_scale: float = 2.0
    factors: str = "smoothed"
    factor_ridge: float = 0.0
    factor_jitter: float = 0.5
    validate: ValidityConfig = field(default_factory=ValidityConfig)
    reject_copies: bool = True
    copy_factor: float = 0.25
    select: str = "matched"
    select_pool: float = 5.0
    select_jitter: Optional[float] = 0.5
    select_spread: float = 1.0
    workers: int = 2
    mesh_resolution: int = 48
    arithmetic: ArithmeticConfig = field(default_factory=ArithmeticConfig)
    targeted: TargetedConfig = field(default_factory=TargetedConfig)
    shard: int = 0
    num_shards: int = 1

    def __post_init__(self):
        _check(self.count >= 0, "generate.count", f"must be >= 0; got {self.count}")
        _check(self.num_shards >= 1 and 0 <= self.shard < self.num_shards, "generate.shard",
               f"must satisfy 0 <= shard < num_shards; got shard={self.shard}, num_shards={self.num_shards}")
        _check(self.max_draws >= self.count, "generate.max_draws",
               f"must be >= generate.count ({self.count}); got {self.max_draws}")
        _check(self.batch >= 1, "generate.batch", f"must be >= 1; got {self.batch}")
        _check(self.seed >= 0, "generate.seed", f"must be >= 0; got {self.seed}")
        _check(self.select in SELECTIONS, "generate.select", f"must be one of {list(SELECTIONS)}; got {self.select!r}")
        _check(self.select_pool >= 1, "generate.select_pool", f"must be >= 1; got {self.select_pool}")
        _check(self.select_jitter is None or (self.select_jitter >= 0 and math.isfinite(self.select_jitter)),
               "generate.select_jitter", f"must be finite and >= 0, or null; got {self.select_jitter}")
        _check_spread(self.select_spread, "generate.select_spread")
        _check(self.workers >= 1, "generate.workers", f"must be >= 1; got {self.workers}")
        check_draw(self, "generate")


@dataclass
class NoveltyConfig:
    canonical: bool = True
    copy_factor: float = 0.25
    max_copy_rate: float = 0.05
    min_nn_ratio: float = 0.5


@dataclass
class GaussianBaselineConfig:
    enabled: bool = True
    variance: float = 0.999


@dataclass
class JitterBaselineConfig:
    enabled: bool = True
    scale: float = 0.05


@dataclass
class BaselinesConfig:
    count: Optional[int] = 200
    gaussian: GaussianBaselineConfig = field(default_factory=GaussianBaselineConfig)
    jitter: JitterBaselineConfig = field(default_factory=JitterBaselineConfig)


@dataclass
class PlotsConfig:
    formats: list[str] = field(default_factory=lambda: ["png", "pdf"])
    bins: int = 30


@dataclass
class EvaluateConfig:
    """conf/evaluate/default.yaml: shape features of parents, clones and baselines (SPEC §5)."""

    resolution: int = 48
    directions: int = 128
    candidates: int = 2
    refine_evals: int = 40
    scanlines: int = 512
    workers: int = 2
    chunk: int = 1000
    shard: int = 0
    num_shards: int = 1
    seed: int = 0
    novelty: NoveltyConfig = field(default_factory=NoveltyConfig)
    baselines: BaselinesConfig = field(default_factory=BaselinesConfig)
    plots: PlotsConfig = field(default_factory=PlotsConfig)

    def __post_init__(self):
        _check(self.workers >= 1, "evaluate.workers", f"must be >= 1; got {self.workers}")
        _check(self.chunk >= 1, "evaluate.chunk", f"must be >= 1; got {self.chunk}")
        _check(self.num_shards >= 1 and 0 <= self.shard < self.num_shards, "evaluate.shard",
               f"must satisfy 0 <= shard < num_shards; got shard={self.shard}, num_shards={self.num_shards}")


@dataclass
class PPCConfig:
    clones: int = 64
    resolution: int = 48


@dataclass
class PriorCheckConfig:
    """conf/prior_check/default.yaml: is the aggregate posterior N(0, I)? (SPEC §6)."""

    chains: int = 4
    warmup: int = 500
    samples: int = 500
    chain_method: str = "vectorized"
    seed: int = 0
    likelihood: str = "aggregate"
    loc_prior_scale: float = 5.0
    scale_prior_scale: float = 5.0
    interval_mass: float = 0.95
    familywise_alpha: float = 0.01
    active_threshold: float = 0.01
    collapse_fraction: float = 0.02
    collapse_kl: float = 0.01
    max_rhat: float = 1.05
    min_ess: int = 100
    ppc: PPCConfig = field(default_factory=PPCConfig)

    def __post_init__(self):
        _one_of(self.chain_method, "prior_check.chain_method", ("vectorized", "sequential", "parallel"))
        _one_of(self.likelihood, "prior_check.likelihood", ("aggregate", "marginal"))
        _check(0 < self.interval_mass < 1, "prior_check.interval_mass", f"must be in (0, 1); got {self.interval_mass}")


# --------------------------------------------------------------------------------------------
# tracking, export


HEADLINE = (
    "serialize/grains", "serialize/median_*", "serialize/p10_iou", "serialize/truth_solids",
    "train/recon", "train/kl", "train/active_units", "train/steps", "train/small_set",
    "generate/sampled", "generate/clones", "generate/rejected", "generate/acceptance_rate", "generate/small_set",
    "evaluate/n", "evaluate/unmeasurable", "evaluate/*/mean_err", "evaluate/*/std_err", "evaluate/*/ks",
    "evaluate/*/ks_p", "evaluate/*/w1", "evaluate/mean_*", "evaluate/novelty/*",
    "prior_check/collapse", "prior_check/location_mismatch", "prior_check/scale_mismatch",
    "prior_check/not_converged", "prior_check/active_units",
    "*/seconds",
)


@dataclass
class TrackingConfig:
    """conf/tracking/<name>.yaml: MLflow."""

    enabled: bool = True
    uri: str = "sqlite:///${paths.work_dir}/mlflow.db"
    artifact_location: str = "${paths.work_dir}/mlartifacts"
    experiment: str = "mbgen"
    fallback_to_local: bool = False
    connect_timeout: int = 10
    tags: dict[str, Any] = field(default_factory=dict)
    # the `study` tag that `python -m mbgen.report --study NAME` reads back (settable without `+`)
    study: Optional[str] = None
    # the parent run's name; null: the command's overrides ("data=ottawa_10,train.beta=0.5"), or "default"
    run_name: Optional[str] = None
    # metrics (`<stage>/<name>`, `*` within one path part) that the parent run carries too
    headline: list[str] = field(default_factory=lambda: list(HEADLINE))


@dataclass
class SdfConfig:
    cells: int = 48
    padding: int = 3


@dataclass
class ClumpConfig:
    cells: int = 40
    check_cells: int = 80
    max_volume_error: float = 0.03
    max_inertia_error: float = 0.05
    min_iou: float = 0.0
    max_spheres: int = 400


@dataclass
class ExportSelectConfig:
    first: Optional[int] = None
    indices: Optional[list[int]] = None
    feature: Optional[str] = None
    range: Optional[list[float]] = None


@dataclass
class LiggghtsConfig:
    atom_type: int = 1
    ntry: int = 1000000


@dataclass
class YadeConfig:
    discretization: int = 30


@dataclass
class LsdemConfig:
    cells: int = 40
    padding: int = 2
    points: int = 1000
    kn: float = 30000.0
    ks: float = 27000.0
    mu: float = 0.4


@dataclass
class GalleryConfig:
    count: int = 8
    resolution: int = 32


@dataclass
class ExportConfig:
    """conf/export/default.yaml: DEM export of clones and/or parents."""

    # one format name, or a list of them
    format: Any = "stl"
    which: str = "clones"
    frame: str = "body"
    units: str = "m"
    density: float = 2650.0
    resolution: int = 64
    overwrite: bool = False
    size_bins: int = 10
    select: ExportSelectConfig = field(default_factory=ExportSelectConfig)
    sdf: SdfConfig = field(default_factory=SdfConfig)
    clump: ClumpConfig = field(default_factory=ClumpConfig)
    liggghts: LiggghtsConfig = field(default_factory=LiggghtsConfig)
    yade: YadeConfig = field(default_factory=YadeConfig)
    lsdem: LsdemConfig = field(default_factory=LsdemConfig)
    gallery: GalleryConfig = field(default_factory=GalleryConfig)

    def __post_init__(self):
        _one_of(self.which, "export.which", ("clones", "parents", "both"))
        _one_of(self.frame, "export.frame", ("body", "scan"))
        _check(self.resolution >= 8, "export.resolution", f"must be >= 8; got {self.resolution}")
        _check(self.density > 0, "export.density", f"must be > 0 (kg/m³); got {self.density}")
        _check(self.size_bins >= 1, "export.size_bins", f"must be >= 1; got {self.size_bins}")


# --------------------------------------------------------------------------------------------
# the whole run


DEFAULT_STAGES = ["segment", "serialize", "train", "generate", "evaluate", "prior_check"]


@dataclass
class SmallSetConfig:
    """How a set of at most `max_parents` scans is trained and drawn instead
    (conf/small_set/default.yaml; `for_parents`). On a dozen grains the VAE learns its parents as a lookup and the
    default draw around their posteriors rejects 38-48 % of draws, most as copies; stopped on novelty, drawn from N(0, I)
    with the factors read through z, and chosen from a wider pool, the same sets lose 3-7 % of draws,
    and the clones sit farther from their parents at much the same spread (experiments/small_data,
    "Small sets: stopped on novelty, a wider pool"). Sets of at most `stretch_max_parents` scans are
    also trained with stretched copies of each grain, which brings the flat and elongated tails back
    (experiments/small_data, "Stretched copies for the smallest sets")."""

    # sets of at most this many parents (0: none); the larger sets keep the settings as composed
    max_parents: int = 30
    # train.novelty_stop.enabled, with its checks drawing as `prior` / `factors` below
    novelty_stop: bool = True
    inactive: str = "park"
    prior: str = "standard"
    factors: str = "conditional"
    select_spread: float = 1.25
    # train.augment.stretches for a set of at most stretch_max_parents scans (and at most max_parents):
    # copies of each grain stretched along its principal axes (at train.augment.stretch), so that the
    # decoder sees each grain at several aspects; the other small sets keep train.augment as composed
    stretches: int = 9
    stretch_max_parents: int = 20

    def __post_init__(self):
        _check(self.max_parents >= 0, "small_set.max_parents", f"must be >= 0; got {self.max_parents}")
        _check(self.stretches >= 0, "small_set.stretches", f"must be >= 0; got {self.stretches}")
        _check(self.stretch_max_parents >= 0, "small_set.stretch_max_parents",
               f"must be >= 0; got {self.stretch_max_parents}")
        _one_of(self.inactive, "small_set.inactive", INACTIVE)
        check_prior_factors(self.prior, self.factors, "small_set")
        _check_spread(self.select_spread, "small_set.select_spread")


@dataclass
class AppConfig:
    """The whole config of one run (conf/config.yaml and one choice per group)."""

    stages: list[str] = field(default_factory=lambda: list(DEFAULT_STAGES))
    # None: Hydra's output folder for this run; a path: re-use an earlier run's artefacts
    run_dir: Optional[str] = None
    seed: int = 0
    progress: bool = True
    # JAX's persistent compilation cache (mbgen.workers.use_compile_cache); None: off
    compile_cache: Optional[str] = "~/.cache/mbgen/jax"
    # a finished stage whose inputs changed since: refuse to go on ("fail") or redo it ("rerun")
    on_stale: str = "fail"
    paths: PathsConfig = field(default_factory=PathsConfig)
    data: DataConfig = field(default_factory=DataConfig)
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    serializer: SerializerConfig = field(default_factory=SerializerConfig)
    model: VAEConfig = field(default_factory=VAEConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    generate: GenerateConfig = field(default_factory=GenerateConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    prior_check: PriorCheckConfig = field(default_factory=PriorCheckConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
    small_set: SmallSetConfig = field(default_factory=SmallSetConfig)

    def __post_init__(self):
        _one_of(self.on_stale, "on_stale", ("fail", "rerun"))


def for_parents(cfg: AppConfig, parents: int) -> tuple[AppConfig, dict[str, Any]]:
    """`cfg` as a set of `parents` scans is trained and drawn: with `small_set`'s settings in
    train and generate when parents <= small_set.max_parents (`SmallSetConfig`), else `cfg`
    itself. Returns (config, the settings changed as {dotted key: value}; empty when none). The
    train and generate stages both call it with the model's parent count, so a model and its
    clones follow one choice; each stage logs what it changed."""
    small = cfg.small_set
    if parents > small.max_parents:
        return cfg, {}
    draw = {"prior": small.prior, "factors": small.factors}
    stop = dataclasses.replace(cfg.train.novelty_stop, enabled=bool(small.novelty_stop), **draw)
    stretch = {"stretches": int(small.stretches)} if parents <= small.stretch_max_parents else {}
    augment = dataclasses.replace(cfg.train.augment, **stretch)
    train = dataclasses.replace(cfg.train, inactive=small.inactive, novelty_stop=stop, augment=augment)
    generate = dataclasses.replace(cfg.generate, select_spread=float(small.select_spread), **draw)
    changed = {"train.inactive": small.inactive, "train.novelty_stop.enabled": bool(small.novelty_stop),
               **{f"train.novelty_stop.{k}": v for k, v in draw.items()},
               **{f"train.augment.{k}": v for k, v in stretch.items()},
               **{f"generate.{k}": v for k, v in draw.items()}, "generate.select_spread": float(small.select_spread)}
    return dataclasses.replace(cfg, train=train, generate=generate), changed


def small_set_for_stage(cfg: AppConfig, parents: int, ctx, stage: str,
                        recorded: dict[str, Any] | None = None) -> tuple[AppConfig, dict[str, Any]]:
    """`for_parents` as the train and generate stages apply it: each setting of `stage`'s that a user
    gave and the small set replaces is warned about, the settings the run went with are tagged on
    its run (``effective.<key>``, beside the params, which are the config as composed) and logged.
    `recorded`: the small-set settings the model was trained with (its config.json), tagged for the
    other stages' keys instead of what the config would change now (the generate stage)."""
    import logging

    log = logging.getLogger(f"mbgen.stages.{stage}")
    small_cfg, changed = for_parents(cfg, parents)
    ours = {k: v for k, v in changed.items() if k.startswith(f"{stage}.")}
    for key, value in small_set_overrides(cfg, ours).items():
        keep = "small_set.stretch_max_parents=0" if key.startswith("train.augment.") else "small_set.max_parents=0"
        log.warning("%s: %s=%s is replaced by the small set's %s (%s keeps it)", stage, key, value, changed[key], keep)
    if changed:
        others = {k: v for k, v in (changed if recorded is None else recorded).items() if not k.startswith(f"{stage}.")}
        ctx.set_tags({f"effective.{k}": v for k, v in {**others, **ours}.items()})
        log.info("%s: %d parents <= small_set.max_parents=%d: %s (small_set.max_parents=0: as composed)", stage,
                 parents, cfg.small_set.max_parents, ", ".join(f"{k}={v}" for k, v in ours.items()))
    return small_cfg, changed


def small_set_overrides(cfg: AppConfig, changed: dict[str, Any]) -> dict[str, Any]:
    """Of `changed` (`for_parents`), the keys whose composed value in `cfg` is not the shipped
    default either: settings a user gave that the small set replaced ({dotted key: composed value})."""
    defaults = {"train": TrainConfig(), "generate": GenerateConfig()}
    out = {}
    for key in changed:
        group, *path = key.split(".")
        ours, shipped = getattr(cfg, group), defaults[group]
        for name in path:
            ours, shipped = getattr(ours, name), getattr(shipped, name)
        if ours != shipped and ours != changed[key]:
            out[key] = ours
    return out


# --------------------------------------------------------------------------------------------
# building and checking


def register_schema() -> None:
    """Store `AppConfig` in Hydra's ConfigStore as ``base_config`` (conf/config.yaml's first default)."""
    from hydra.core.config_store import ConfigStore

    from omegaconf import OmegaConf

    ConfigStore.instance().store(name=SCHEMA_NAME, node=AppConfig)
    if not OmegaConf.has_resolver("mbgen.n_control"):
        OmegaConf.register_new_resolver("mbgen.n_control", n_control)


def n_control(n, n_max) -> int:
    """The avatars' control-point count that a model trained on them sees: n, or the cap of
    n=auto (adaptive avatars are padded with k = 0 to n_max)."""
    return int(n_max) if str(n).strip().lower() == "auto" else int(n)


def compose(overrides=(), *, work_dir=None):
    """The config as the CLI builds it, without running Hydra's app; returns a resolved DictConfig.

    Parameters
    ----------
    overrides : sequence of str
        Hydra overrides, e.g. ``["data=cobble_20", "train.steps=100"]``.
    work_dir : path, optional
        Stands for ``paths.work_dir`` (Hydra's ``runtime.cwd``, which only exists inside the app);
        default: the current folder.

    Raises
    ------
    ConfigError
        When an override or a config file does not fit the schema.
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from hydra.initialize import get_gh_backup, restore_gh_from_backup
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    register_schema()
    overrides = list(overrides)
    # inside a running Hydra app (a stage calling a library default) the app's state is kept
    backup = get_gh_backup()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = hydra_compose(config_name="config", overrides=overrides)
    except (HydraException, OmegaConfBaseException) as exc:
        raise ConfigError(f"config overrides {overrides}: {_reason(exc)}") from exc
    finally:
        restore_gh_from_backup(backup)
    if OmegaConf.is_interpolation(cfg.paths, "work_dir"):
        cfg.paths.work_dir = str(Path(work_dir or os.getcwd()).resolve())
    try:
        OmegaConf.resolve(cfg)
    except OmegaConfBaseException as exc:
        raise ConfigError(f"config overrides {overrides}: {_reason(exc)}") from exc
    return cfg


def _reason(exc: BaseException) -> str:
    """The useful part of a Hydra/omegaconf error (its first lines, and its cause's)."""
    text = str(exc).strip()
    cause = exc.__cause__
    if cause is not None and str(cause).strip() and str(cause).strip() not in text:
        text = f"{text}: {str(cause).strip()}"
    return text.splitlines()[0] if len(text) > 2000 else " ".join(text.split("\n")[:6])


def _unknown_keys(node, schema_type, prefix: str = "") -> None:
    """Raise ConfigError for the first key of `node` (a DictConfig) that `schema_type` does not have."""
    fields = {f.name: f for f in dataclasses.fields(schema_type)}
    types = _field_types(schema_type)
    for key in node.keys():
        name = f"{prefix}{key}"
        if key not in fields:
            near = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f"did you mean '{prefix}{near[0]}'? " if near else ""
            raise ConfigError(
                f"unknown config key '{name}'; {hint}fix its spelling or remove it "
                f"(known keys{' of ' + prefix.rstrip('.') if prefix else ''}: {', '.join(fields)})"
            )
        sub = types.get(key)
        if dataclasses.is_dataclass(sub):
            child = node._get_node(key)
            if hasattr(child, "keys") and not _is_none(child):
                _unknown_keys(child, sub, name + ".")


def _is_none(node) -> bool:
    try:
        return node._is_none()
    except AttributeError:
        return node is None


@functools.lru_cache(maxsize=None)
def _field_types(schema_type) -> dict:
    import typing

    return typing.get_type_hints(schema_type)


def validate(cfg) -> AppConfig:
    """Check the whole config and return it typed: attribute access, plain Python values.

    Accepts the DictConfig of the CLI or of `compose` (or any mapping-like config of the same
    shape); interpolations are resolved.

    Raises
    ------
    ConfigError
        For an unknown key anywhere (also one added with ``+``), a value of the wrong type, or a
        value out of range; the message names the key and what to do.
    """
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if not isinstance(cfg, DictConfig):
        cfg = OmegaConf.create(cfg)
    _unknown_keys(cfg, AppConfig)
    try:
        typed = OmegaConf.merge(OmegaConf.structured(AppConfig), cfg)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None)
        raise ConfigError(f"config key '{key}': {_reason(exc)}; give it a value of the schema's type "
                          f"(mbgen.config)") from exc
    try:
        app = OmegaConf.to_object(typed)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None)
        cause = exc.__cause__ if isinstance(exc.__cause__, ValueError) else None
        if cause is not None:
            raise ConfigError(f"{cause}; fix it in the config or on the command line") from exc
        raise ConfigError(f"config key '{key}': {_reason(exc)}") from exc
    except ValueError as exc:
        raise ConfigError(f"{exc}; fix it in the config or on the command line") from exc
    if app.small_set.max_parents > 0:
        # what the train and generate stages will run on a small set, checked now, not when they start
        try:
            for_parents(app, 0)
        except ValueError as exc:
            raise ConfigError(f"{exc} (the settings a small set runs with, small_set.max_parents="
                              f"{app.small_set.max_parents}); fix it in the config or on the command line") from exc
    return app


def to_dict(cfg: AppConfig) -> dict:
    """The typed config as plain nested dicts and lists (for tracking and manifests)."""
    return dataclasses.asdict(cfg)


@functools.lru_cache(maxsize=None)
def _group_node(group: str, option: str):
    cfg = validate(compose([f"{group}={option}"]))
    node = cfg
    for part in group.replace("/", ".").split("."):
        node = getattr(node, part)
    return node


def group_defaults(group: str, option: str):
    """The typed defaults of one config file, e.g. ``group_defaults("data/synth", "cobble")``.

    Library defaults that live in ``conf/`` (the synthetic populations, the serializer choices)
    come from here, composed as in the app. Returns a fresh copy each call.
    """
    import copy

    return copy.deepcopy(_group_node(group, option))
