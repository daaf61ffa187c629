"""Tiny stages for testing the pipeline plumbing and tracking without the real stages' cost."""

import numpy as np


def produce(cfg, ctx):
    np.save(ctx.stage_dir / "numbers.npy", np.arange(cfg.seed + 3))
    for step in range(3):
        ctx.log_metrics({"loss": 1.0 / (step + 1)}, step=step)
    return {"count": cfg.seed + 3}


def consume(cfg, ctx):
    numbers = np.load(ctx.artefact("producer", "numbers.npy"))
    out = ctx.stage_dir / "sum.txt"
    out.write_text(str(numbers.sum()))
    ctx.log_artifact(out)
    return {"sum": float(numbers.sum())}


def report(cfg, ctx):
    total = ctx.artefact("consumer", "sum.txt").read_text()
    (ctx.stage_dir / "report.txt").write_text(f"sum {total}")
    return {}


def headliner(cfg, ctx):
    """Logs a final metric it also returns (to be logged once), a curve, and a tag."""
    for step in range(2):
        ctx.log_metrics({"curve": float(step)}, step=step)
    ctx.log_metrics({"phi/mean_err": 0.25, "gaussian/phi/mean_err": 0.5})
    ctx.set_tags({"verdict": "pass"})
    return {"phi/mean_err": 0.25, "extra": 3.0}


def jax_devices(cfg, ctx):
    """Starts JAX's backends, as every real stage does."""
    import jax

    (ctx.stage_dir / "devices.txt").write_text(str(jax.devices()))
    return {}


def jitter_clones(cfg, ctx):
    """A stand-in for generate: the parents jittered (no model to train)."""
    from mbgen.compare import jitter_baseline
    from mbgen.metaball import AvatarSet

    parents = AvatarSet.load(ctx.artefact("serialize", "avatars.npz"))
    clones = jitter_baseline(parents, 8, np.random.default_rng(cfg.seed), jitter=0.05)
    clones.save(ctx.stage_dir / "clones.npz")
    return {"sampled": 8.0, "clones": float(len(clones))}


def overwrite_then_fail(cfg, ctx):
    np.save(ctx.stage_dir / "numbers.npy", np.arange(100))
    raise RuntimeError("interrupted")


def interrupt(cfg, ctx):
    raise KeyboardInterrupt


def sleep(cfg, ctx):
    import time

    (ctx.stage_dir / "started").write_text("")
    time.sleep(600)


def explode(cfg, ctx):
    (ctx.stage_dir / "half.txt").write_text("half")
    raise RuntimeError("interrupted")


def register(monkeypatch=None):
    from mbgen import pipeline

    stages = dict(pipeline.STAGES)
    stages["producer"] = ("toy_stages:produce", ())
    stages["consumer"] = ("toy_stages:consume", ("producer",))
    stages["reporter"] = ("toy_stages:report", ("consumer",))
    stages["explode"] = ("toy_stages:explode", ())
    stages["interrupt"] = ("toy_stages:interrupt", ())
    stages["sleeper"] = ("toy_stages:sleep", ())
    stages["headliner"] = ("toy_stages:headliner", ())
    stages["jax_devices"] = ("toy_stages:jax_devices", ())
    if monkeypatch is None:  # a CLI started by a test (tests/run_cli.py)
        pipeline.STAGES.update(stages)
    else:
        monkeypatch.setattr(pipeline, "STAGES", stages)
