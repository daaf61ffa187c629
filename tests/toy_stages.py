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
    if monkeypatch is None:  # a CLI started by a test (tests/run_cli.py)
        pipeline.STAGES.update(stages)
    else:
        monkeypatch.setattr(pipeline, "STAGES", stages)
