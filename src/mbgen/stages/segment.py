"""Stage `segment`: whatever the data set is, hand serialize one file of grains (segment/grains.npz).

- ``data.source: synthetic``: make the population's grains (mbgen.synth) from the seed; each grain
  keeps its true closed mesh.
- ``data.source: volume``: read a greyscale scan, segment it (mbgen.segment.steps), write the label
  volume (labels.npy), the per-grain table (grains.csv) and each grain's marching-cubes surface.
- ``meshes`` / ``clouds`` / ``labels``: read them (mbgen.io.grains.load_grains); with
  ``data.on_error: skip`` the files left out are listed in skipped.csv (file, reason).

Everything is computed before anything is written, and each file is written atomically, so a
failure leaves no partial output.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mbgen.config import SOURCES, AppConfig
from mbgen.io.files import atomic_write
from mbgen.segment.steps import report_markdown


def run(cfg: AppConfig, ctx) -> dict[str, float]:
    """Write segment/grains.npz (and, for volumes, labels.npy and grains.csv); returns metrics."""
    from mbgen.io.grains import GrainSet

    data = cfg.data
    source = str(data.source)
    if source not in SOURCES:
        raise ValueError(f"data.source must be one of {SOURCES}, got {source!r}")
    out = ctx.stage_dir
    metrics: dict[str, float] = {}
    extra: dict[str, callable] = {}
    meta = {"data": str(data.name), "scale": float(data.scale)}
    if source == "synthetic":
        grains = _synthetic_grains(cfg)
    elif source == "volume":
        grains, labels, table, report = _segment_scan(cfg)
        metrics.update({k: float(v) for k, v in report.items()})
        extra["labels.npy"] = lambda tmp: _save_npy(tmp, labels)
        extra["grains.csv"] = lambda tmp: table.to_csv(tmp, index=False)
        extra["report.md"] = lambda tmp: Path(tmp).write_text(report_markdown(report, str(data.units)))
    else:
        from mbgen.io.datasets import load_dataset

        loaded = load_dataset(data)
        grains, meta = loaded.grains, loaded.meta
        if data.on_error == "skip":
            import pandas as pd

            skipped = pd.DataFrame(meta["skipped"], columns=["file", "reason"])
            extra["skipped.csv"] = lambda tmp: skipped.to_csv(tmp, index=False)
            metrics["skipped"] = float(len(skipped))
    gs = GrainSet(grains=grains, source=source, units=str(data.units), meta=meta)
    for name, write in extra.items():
        atomic_write(out / name, write)
    gs.save(out / "grains.npz")
    metrics["grains"] = float(len(grains))
    ctx.log_metrics(metrics)
    return metrics


def _save_npy(tmp, array):
    with open(tmp, "wb") as fh:
        np.save(fh, array)


def _synthetic_grains(cfg: AppConfig):
    from mbgen.io.grains import Grain
    from mbgen.synth import make_grains

    data = cfg.data
    knobs = dataclasses.asdict(data.synth)
    if knobs["units"] != str(data.units):
        raise ValueError(
            f"data.units is {data.units!r} but population {data.population!r} is made in {knobs['units']!r}; "
            f"set data.units={knobs['units']}"
        )
    meshes = make_grains(str(data.population), int(data.count), seed=int(data.seed), **knobs)
    # marching-cubes vertices of the implicit field are spread evenly over the surface
    return [
        Grain(name=f"{data.population}_{i:05d}", points=m.vertices.copy(), normals=m.vertex_normals.copy(),
              mesh=m, units=str(data.units))
        for i, m in enumerate(meshes)
    ]


def _segment_scan(cfg: AppConfig):
    from mbgen.io.grains import grains_from_labels, warn_implausible_sizes
    from mbgen.io.volumes import read_volume
    from mbgen.progress import progress
    from mbgen.segment.steps import segment_volume

    data, seg = cfg.data, cfg.segment
    if data.path is None:
        raise ValueError("data.source=volume needs data.path (a TIFF stack, slice folder, .npy, raw or .mat)")
    raw = data.raw
    vol = read_volume(data.path, raw_shape=raw.shape, raw_dtype=raw.dtype, raw_order=str(raw.order))
    voxel_size = float(data.voxel_size) * float(data.scale)
    result = segment_volume(vol, voxel_size=voxel_size, name=str(data.path),
                            progress=lambda it, desc: progress(it, desc=desc, enabled=cfg.progress),
                            **dataclasses.asdict(seg))
    if result.report["grains"] == 0:
        raise ValueError(f"{data.path}: no grain is left after dropping border and small grains ({result.report})")
    grains = grains_from_labels(result.labels, voxel_size, units=str(data.units),
                                min_voxels=int(seg.min_voxels), prefix=Path(str(data.path)).stem)
    warn_implausible_sizes(grains, str(data.units), where=str(data.path))
    return grains, result.labels, result.table, result.report
