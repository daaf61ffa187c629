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


def explode(cfg, ctx):
    (ctx.stage_dir / "half.txt").write_text("half")
    raise RuntimeError("interrupted")


def register(monkeypatch):
    from mbgen import pipeline

    stages = dict(pipeline.STAGES)
    stages["producer"] = ("toy_stages:produce", ())
    stages["consumer"] = ("toy_stages:consume", ("producer",))
    stages["explode"] = ("toy_stages:explode", ())
    stages["missing"] = ("mbgen.not_a_module:run", ())
    monkeypatch.setattr(pipeline, "STAGES", stages)
