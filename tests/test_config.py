"""The typed config: the schema's defaults are the shipped YAML's, and bad configs fail clearly."""

from __future__ import annotations

import dataclasses

import pytest
from omegaconf import OmegaConf

from mbgen import config as C
from mbgen.vae.models import VAEConfig
from mbgen.vae.train import TrainConfig

GROUPS = {
    "paths": C.PathsConfig, "data": C.DataConfig, "segment": C.SegmentConfig, "serializer": C.SerializerConfig,
    "model": VAEConfig, "train": TrainConfig, "generate": C.GenerateConfig, "evaluate": C.EvaluateConfig,
    "prior_check": C.PriorCheckConfig, "tracking": C.TrackingConfig, "export": C.ExportConfig,
    "small_set": C.SmallSetConfig,
}


@pytest.fixture(scope="module")
def default_cfg(tmp_path_factory):
    return C.compose(work_dir=tmp_path_factory.mktemp("work"))


def _without_interpolations(d: dict, raw: dict) -> dict:
    """`d` with the keys whose shipped value is an interpolation of a path dropped (they resolve per run)."""
    out = {}
    for key, val in d.items():
        if isinstance(val, dict) and isinstance(raw.get(key), dict):
            out[key] = _without_interpolations(val, raw[key])
        elif not (isinstance(raw.get(key), str) and "${paths." in raw[key] or "${hydra:" in str(raw.get(key))):
            out[key] = val
    return out


@pytest.mark.parametrize("group", list(GROUPS))
def test_dataclass_defaults_are_the_shipped_yaml(default_cfg, group):
    app = C.validate(default_cfg)
    got = dataclasses.asdict(getattr(app, group))
    want = dataclasses.asdict(GROUPS[group]())
    raw = OmegaConf.to_container(OmegaConf.load(C.CONF_DIR / group / ("vae.yaml" if group == "model" else "default.yaml")))
    assert _without_interpolations(got, raw) == _without_interpolations(want, raw)


def test_path_defaults_are_the_shipped_interpolations():
    raw = OmegaConf.to_container(OmegaConf.load(C.CONF_DIR / "paths" / "default.yaml"))
    assert dataclasses.asdict(C.PathsConfig()) == raw
    track = OmegaConf.to_container(OmegaConf.load(C.CONF_DIR / "tracking" / "default.yaml"))
    assert (C.TrackingConfig().uri, C.TrackingConfig().artifact_location) == (track["uri"], track["artifact_location"])


def test_top_level_defaults_are_the_shipped_yaml(default_cfg):
    app = C.validate(default_cfg)
    want = C.AppConfig()
    assert (app.stages, app.run_dir, app.seed, app.progress, app.on_stale) == (
        want.stages, want.run_dir, want.seed, want.progress, want.on_stale)


def test_validate_gives_typed_values(default_cfg):
    app = C.validate(default_cfg)
    assert isinstance(app, C.AppConfig)
    assert isinstance(app.model, VAEConfig) and app.model.encoder == (1024, 512, 256, 128)
    assert isinstance(app.train, TrainConfig) and app.train.augment.rotations == 0
    assert app.serializer.ga.population == 16 and app.model.n_control == app.serializer.n
    assert app.generate.copy_factor == app.evaluate.novelty.copy_factor


@pytest.mark.parametrize("override, words", [
    ("+trian.steps=10", ["unknown config key 'trian'", "did you mean 'train'"]),
    ("++serializer.ga.popul=3", ["unknown config key 'serializer.ga.popul'", "serializer.ga.population"]),
    ("train.steps=abc", ["train.steps", "abc"]),
    ("train.steps=-1", ["train.steps must be >= 1"]),
    ("on_stale=maybe", ["on_stale must be one of fail, rerun"]),
    ("serializer.gs.optimizer=lbfgs", ["serializer.gs.optimizer must be one of sgd, adam"]),
    ("serializer.n=0", ["serializer.n must be >= 1", "got 0"]),
    ("serializer.orient_agree=1.5", ["serializer.orient_agree must be in (-1, 1)", "got 1.5"]),
    ("data.units=furlongs", ["data.units must be one of m, cm, mm, um", "got 'furlongs'"]),
    ("data.on_error=ignore", ["data.on_error must be one of fail, skip"]),
    ("data.repair=fill", ["data.repair must be one of none, largest_component"]),
    ("data.scale=0", ["data.scale must be > 0"]),
    ("data.scale=1000", ["data.scale applies to lengths read from files", "data.synth.units"]),
    ("small_set.max_parents=-1", ["small_set.max_parents must be >= 0"]),
    ("small_set.prior=flat", ["small_set.prior must be one of standard, aggregate"]),
    ("small_set.factors=some", ["small_set.factors must be one of"]),
    ("small_set.inactive=drop", ["small_set.inactive must be one of keep, park"]),
    ("small_set.select_spread=0", ["small_set.select_spread must be finite and > 0"]),
    ("small_set.stretches=-1", ["small_set.stretches must be >= 0"]),
    ("small_set.stretch_max_parents=-2", ["small_set.stretch_max_parents must be >= 0"]),
    ("generate.select_spread=inf", ["generate.select_spread must be finite and > 0"]),
    # a small set's novelty checks are checked up front, though the composed novelty_stop is off
    ("train.novelty_stop.every=0", ["train.novelty_stop", "the settings a small set runs with"]),
])
def test_bad_configs_fail_with_the_key_named(tmp_path, override, words):
    with pytest.raises(C.ConfigError) as err:
        C.validate(C.compose([override], work_dir=tmp_path))
    for w in words:
        assert w in str(err.value)


def test_a_small_set_is_trained_and_drawn_with_the_small_set_settings(default_cfg, tmp_path):
    app = C.validate(default_cfg)
    assert dataclasses.asdict(app.small_set) == dataclasses.asdict(C.SmallSetConfig())
    assert app.small_set.max_parents == 30 and (app.generate.prior, app.train.inactive) == ("aggregate", "keep")
    # one parent more than max_parents: the config as composed, the same object
    same, changed = C.for_parents(app, 31)
    assert same is app and changed == {}
    # 21-30 parents: a small set, without stretched copies
    small, changed = C.for_parents(app, 30)
    assert small.train.augment == app.train.augment and "train.augment.stretches" not in changed
    assert small.train.inactive == "park" and small.generate.select_spread == 1.25
    small, changed = C.for_parents(app, 20)
    s = app.small_set
    assert (small.train.inactive, small.train.novelty_stop.enabled) == (s.inactive, s.novelty_stop) == ("park", True)
    # the novelty checks draw as the small set's generation draws
    for g in (small.train.novelty_stop, small.generate):
        assert (g.prior, g.factors) == ("standard", "conditional")
    assert small.generate.select_spread == 1.25 and app.generate.select_spread == 1.0
    # stretched copies of each grain in training, at the composed stretch
    assert (small.train.augment.stretches, app.train.augment.stretches) == (9, 0)
    assert small.train.augment.stretch == app.train.augment.stretch
    assert changed == {"train.inactive": "park", "train.novelty_stop.enabled": True,
                       "train.novelty_stop.prior": "standard", "train.novelty_stop.factors": "conditional",
                       "train.augment.stretches": 9, "generate.prior": "standard", "generate.factors": "conditional", "generate.select_spread": 1.25}
    # everything else is the composed config's
    assert dataclasses.replace(small, train=app.train, generate=app.generate) == app
    assert small.train.steps == app.train.steps and small.generate.count == app.generate.count
    # 0: no set is small
    off = dataclasses.replace(app, small_set=dataclasses.replace(app.small_set, max_parents=0))
    assert C.for_parents(off, 1) == (off, {})
    # what a user gave that the small set replaces (the shipped defaults are not named)
    assert C.small_set_overrides(app, changed) == {}
    given = C.validate(C.compose(["generate.factors=parent", "train.inactive=park", "train.augment.stretches=3"],
                                 work_dir=tmp_path))
    assert C.small_set_overrides(given, C.for_parents(given, 5)[1]) == {
        "train.novelty_stop.factors": "parent", "generate.factors": "parent", "train.augment.stretches": 3}
    # 21 scans: the user's stretches are kept, so not named
    assert C.small_set_overrides(given, C.for_parents(given, 21)[1]) == {
        "train.novelty_stop.factors": "parent", "generate.factors": "parent"}
    assert C.for_parents(given, 21)[0].train.augment.stretches == 3
    # stretch_max_parents above max_parents: only the small sets get stretches
    wide = dataclasses.replace(app, small_set=dataclasses.replace(app.small_set, stretch_max_parents=50))
    assert C.for_parents(wide, 31) == (wide, {}) and C.for_parents(wide, 30)[0].train.augment.stretches == 9
    # a small-set draw that needs the aggregate prior is refused, naming the key
    with pytest.raises(ValueError, match="small_set.factors .smoothed. needs small_set.prior=aggregate"):
        dataclasses.replace(app.small_set, factors="smoothed")


def test_validate_checks_plain_configs_too(default_cfg):
    plain = OmegaConf.to_container(default_cfg)
    plain["train"]["steps"] = "many"
    with pytest.raises(C.ConfigError, match="train.steps"):
        C.validate(plain)
    plain["train"]["steps"] = 10
    plain["data"]["synth"]["roughnes"] = 0.1
    with pytest.raises(C.ConfigError, match="unknown config key 'data.synth.roughnes'"):
        C.validate(plain)


def test_polymorphic_keys_take_their_shapes(tmp_path):
    app = C.validate(C.compose(["export.format=[stl,vtk]", "segment.threshold=300",
                                "+generate.targeted.ranges.volume=[1,2]"], work_dir=tmp_path))
    assert list(app.export.format) == ["stl", "vtk"] and app.segment.threshold == 300
    assert set(app.generate.targeted.ranges) == {"sphericity", "volume"}


def test_to_dict_is_plain(default_cfg):
    d = C.to_dict(C.validate(default_cfg))
    assert d["train"]["augment"] == {"rotations": 0, "shuffle": False, "stretches": 0, "stretch": 0.1}
    assert d["serializer"]["ga"]["population"] == 16
    assert OmegaConf.create(d)  # plain containers only


def test_group_defaults_reads_one_choice():
    cob = C.group_defaults("data/synth", "cobble")
    assert isinstance(cob, C.SynthConfig) and cob.units == "m"
    assert C.group_defaults("serializer", "nlopt").optimizer.name == "nlopt"
