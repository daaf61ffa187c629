"""The settings of the style-learner: the model's sizes and the training's options, as plain
dataclasses (the schema of the `model` and `train` config groups, `mbgen.config`).

They live apart from `mbgen.vae.models` and `mbgen.vae.train` so that reading and checking a
config imports neither JAX nor Flax: the `mbgen` command refuses a bad override in well under a
second instead of after ~3 s of imports.
"""

from __future__ import annotations

import dataclasses
import math

__all__ = ["INACTIVE", "PRIORS", "CONDITION_NAMES", "FACTOR_DRAWS", "check_draw", "check_prior_factors", "AnnealerConfig", "AugmentConfig", "NoveltyStopConfig", "TrainConfig", "VAEConfig"]

# what the model sees of control points with k <= 0 (`mbgen.vae.data.park_inactive`)
INACTIVE = ("keep", "park")


# not frozen: Hydra merges the YAML into this schema (mbgen.config), which a read-only node refuses;
# hashable all the same, because the model keeps it as static graph data for jit
@dataclasses.dataclass(unsafe_hash=True)
class VAEConfig:
    """Sizes of the style-learner (conf/model/vae.yaml); the defaults are the paper's (§3.1).

    Parameters
    ----------
    n_control : int
        Control points per avatar; the input size is d = 4 n (160 for n = 40).
    encoder : tuple of int
        Hidden widths of the encoder MLP, input side first.
    latent : int
        Size of z.
    decoder : tuple of int
        Hidden widths of the decoder MLP, latent side first (the mirror of `encoder`).
    negative_slope : float
        Slope of the leaky ReLU for negative inputs.
    condition : int
        Size of the condition vector c the decoder reads beside z (0: an unconditional VAE, the
        paper's; the train stage sets it from `train.condition`, see `mbgen.vae.data.Standardizer`).
    """

    n_control: int = 40
    encoder: tuple[int, ...] = (1024, 512, 256, 128)
    latent: int = 128
    decoder: tuple[int, ...] = (128, 256, 512, 1024)
    negative_slope: float = 0.01
    condition: int = 0

    def __post_init__(self):
        object.__setattr__(self, "encoder", tuple(int(x) for x in self.encoder))
        object.__setattr__(self, "decoder", tuple(int(x) for x in self.decoder))
        for name, val in (("n_control", self.n_control), ("latent", self.latent)):
            if int(val) < 1:
                raise ValueError(f"model.{name} must be >= 1, got {val}")
        if int(self.condition) < 0:
            raise ValueError(f"model.condition must be >= 0, got {self.condition}")
        for name, widths in (("encoder", self.encoder), ("decoder", self.decoder)):
            if any(w < 1 for w in widths):
                raise ValueError(f"model.{name} widths must be >= 1, got {list(widths)}")

    @property
    def d(self) -> int:
        """Input dimension 4 n: (k, x, y, z) per control point."""
        return 4 * int(self.n_control)

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "encoder": list(self.encoder), "decoder": list(self.decoder)}


# not frozen: these are the schema of the `train` group (mbgen.config), and Hydra merges the YAML
# into the schema, which a read-only (frozen) node refuses
@dataclasses.dataclass
class AnnealerConfig:
    """Distribution annealer: the weight β of the KL term (paper §2.2; conf/train/default.yaml).

    enabled=False keeps β = 1 from the first step (the ablation). `schedule` "linear" rises from 0
    to 1 over `steps`; "cyclical" repeats `cycles` ramps within `steps`, each rising over the first
    `ratio` of its cycle and then holding 1 (Fu et al. 2019); after `steps`, β = 1.
    """

    enabled: bool = True
    steps: int = 1000
    schedule: str = "linear"
    cycles: int = 4
    ratio: float = 0.5

    def __post_init__(self):
        if self.schedule not in ("linear", "cyclical"):
            raise ValueError(f"train.annealer.schedule must be 'linear' or 'cyclical', got '{self.schedule}'")
        if self.enabled and self.steps < 1:
            raise ValueError(f"train.annealer.steps must be >= 1, got {self.steps}")
        if self.schedule == "cyclical" and (self.cycles < 1 or not 0 < self.ratio <= 1):
            raise ValueError(f"train.annealer: cycles must be >= 1 and 0 < ratio <= 1, got {self.cycles}, {self.ratio}")


@dataclasses.dataclass
class AugmentConfig:
    """Training-set augmentation (conf/train/default.yaml, `augment` block).

    rotations: random rotations per grain of the control-point coordinates (9: the paper's x10
    data; 0: off). shuffle: a fresh random permutation of the control points each time a sample
    is drawn (paper §3.2). stretches: copies per grain stretched along its principal axes by
    volume-keeping factors exp(stretch · (e − mean e)), e ~ N(0, I₃) (`mbgen.vae.data.augment_stretches`;
    0: off). Not the paper's: unlike the rotations it changes the solid.
    """

    rotations: int = 0
    shuffle: bool = False
    stretches: int = 0
    stretch: float = 0.1

    def __post_init__(self):
        if self.rotations < 0:
            raise ValueError(f"train.augment.rotations must be >= 0, got {self.rotations}")
        if self.stretches < 0:
            raise ValueError(f"train.augment.stretches must be >= 0, got {self.stretches}")
        if not (self.stretch >= 0 and math.isfinite(self.stretch)):
            raise ValueError(f"train.augment.stretch must be finite and >= 0, got {self.stretch}")


PRIORS = ("standard", "aggregate")
# what a conditional decoder reads beside z (mbgen.vae.data.CONDITIONS maps each to its function)
CONDITION_NAMES = ("none", "aspect", "aspect_sphericity")
FACTOR_DRAWS = ("independent", "conditional", "parent", "smoothed")


def check_prior_factors(prior: str, factors: str, where: str) -> None:
    """A clone draw's `prior` and `factors` (generate, train.novelty_stop and small_set take them);
    a ValueError names `where`.<key>."""
    if prior not in PRIORS:
        raise ValueError(f"{where}.prior must be one of {', '.join(PRIORS)}; got {prior!r}")
    if factors not in FACTOR_DRAWS:
        raise ValueError(f"{where}.factors must be one of {', '.join(FACTOR_DRAWS)}; got {factors!r}")
    if factors in ("parent", "smoothed") and prior != "aggregate":
        raise ValueError(f"{where}.factors '{factors}' needs {where}.prior=aggregate (it draws each clone's "
                         f"parent); got prior={prior!r}")


def check_draw(cfg, where: str) -> None:
    """The clone draw's settings (`prior`, `prior_scale`, `factors`, `factor_ridge`, `factor_jitter`
    of `cfg`), as generate and train.novelty_stop take them; a ValueError names `where`.<key>."""
    def need(ok, key, message):
        if not ok:
            raise ValueError(f"{where}.{key} {message}")

    check_prior_factors(cfg.prior, cfg.factors, where)
    need(cfg.prior_scale > 0, "prior_scale", f"must be > 0; got {cfg.prior_scale}")
    need(cfg.factor_ridge >= 0, "factor_ridge", f"must be >= 0; got {cfg.factor_ridge}")
    need(cfg.factor_jitter >= 0, "factor_jitter", f"must be >= 0; got {cfg.factor_jitter}")


@dataclasses.dataclass
class NoveltyStopConfig:
    """Early stopping on novelty (conf/train/default.yaml, `novelty_stop` block).

    Every `every` steps, `draws` clones are drawn as the generate stage draws them (`prior`,
    `prior_scale`, `factors`, `factor_jitter`, `factor_ridge`: conf/train/default.yaml takes
    generate's; an aggregate prior reads the parents' posteriors as the model being trained
    encodes them at that check; the keys are fixed, so the checks differ only by the model), and
    decoded. The fraction
    that copy a parent's shape (`mbgen.compare.nearest_shapes`, nearer than `copy_factor` × the
    parents' median nearest-other-parent distance: generation's copy filter) is taken. Training
    stops at the first check over `max_copy_rate` and keeps the state of the last check under it
    (the first check's, if none was). Why: on a dozen grains the ELBO's optimum is the
    empirical distribution itself, so a longer-trained model draws more copies (ottawa_10:
    7 % at 4,000 steps, 33 % at 10,000, experiments/clone_spread); the check is the held-out
    criterion a set that small cannot spare grains for.
    """

    enabled: bool = False
    every: int = 1000
    draws: int = 256
    max_copy_rate: float = 0.05
    copy_factor: float = 0.25
    prior: str = "aggregate"
    prior_scale: float = 2.0
    factors: str = "smoothed"
    factor_jitter: float = 0.5
    factor_ridge: float = 0.0

    def __post_init__(self):
        if self.enabled:  # off, its draw settings (generate's, through the YAML) are generate's to check
            check_draw(self, "train.novelty_stop")
        if self.enabled and (self.every < 1 or self.draws < 1):
            raise ValueError(f"train.novelty_stop: every and draws must be >= 1, got {self.every}, {self.draws}")
        if not 0 <= self.max_copy_rate <= 1:
            raise ValueError(f"train.novelty_stop.max_copy_rate must be in [0, 1], got {self.max_copy_rate}")
        if self.copy_factor <= 0:
            raise ValueError(f"train.novelty_stop.copy_factor must be > 0, got {self.copy_factor}")


@dataclasses.dataclass
class TrainConfig:
    """Optimisation settings; the defaults are conf/train/default.yaml's (see there for why), and
    `TrainConfig.paper()` gives the paper's (§3.1)."""

    steps: int = 20000
    batch_size: int = 64
    learning_rate: float = 1e-4
    seed: int = 0
    standardize: str = "channel"
    size: str = "factored"
    slots: str = "matched"
    slot_radius: float = 0.0
    condition: str = "aspect"
    condition_noise: float = 0.0
    inactive: str = "keep"
    recon_weight: float = 1000.0
    scan_steps: int = 100
    checkpoint_every: int = 1000
    annealer: AnnealerConfig = dataclasses.field(default_factory=AnnealerConfig)
    augment: AugmentConfig = dataclasses.field(default_factory=AugmentConfig)
    novelty_stop: NoveltyStopConfig = dataclasses.field(default_factory=NoveltyStopConfig)

    def __post_init__(self):
        for name in ("steps", "batch_size", "scan_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        if self.learning_rate <= 0:
            raise ValueError(f"train.learning_rate must be > 0, got {self.learning_rate}")
        if self.slot_radius < 0:
            raise ValueError(f"train.slot_radius must be >= 0, got {self.slot_radius}")
        if self.condition not in CONDITION_NAMES:
            raise ValueError(f"train.condition must be one of {', '.join(CONDITION_NAMES)}; got '{self.condition}'")
        if self.condition_noise < 0:
            raise ValueError(f"train.condition_noise must be >= 0, got {self.condition_noise}")
        if self.inactive not in INACTIVE:
            raise ValueError(f"train.inactive must be one of {list(INACTIVE)}, got '{self.inactive}'")

    @classmethod
    def paper(cls, **changes) -> "TrainConfig":
        """The paper's training (§3.1, §3.2): 3000 steps, physical sizes, sorted slots, no condition,
        Eq. 2 unweighted, 9 extra rotations and shuffling; `changes` replace any of these."""
        base = dict(steps=3000, size="joint", slots="sorted", condition="none", recon_weight=1.0,
                    augment=AugmentConfig(rotations=9, shuffle=True))
        return cls(**{**base, **changes})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
