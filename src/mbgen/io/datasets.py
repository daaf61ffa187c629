"""A data-set config (`conf/data/*.yaml`) -> the grains it names, for sources that need no segmentation."""

from __future__ import annotations

from pathlib import Path

from mbgen.io.grains import GrainSet, load_grains

__all__ = ["FILE_SOURCES", "load_dataset"]

# sources read straight from files; `volume` (greyscale) is segmented and `synthetic` is generated
FILE_SOURCES = ("meshes", "clouds", "labels")


def load_dataset(data) -> GrainSet:
    """Read the grains of a `meshes`, `clouds` or `labels` data-set config (`mbgen.config.DataConfig`).

    When the config names `truth_meshes` (a folder of closed meshes with the same file stems as
    the grains), those meshes are attached as the grains' true solids, for fit IoU. The set's
    `meta` records the data set's name, `scale` and, with ``on_error="skip"``, the files left out
    (``skipped``: a list of [file, reason]).
    """
    if data.source not in FILE_SOURCES:
        raise ValueError(f"data.source={data.source!r} is not read from files (file sources: {', '.join(FILE_SOURCES)})")
    if not data.path:
        raise ValueError(f"data set '{data.name}': data.path is required for source '{data.source}'")
    scale = float(getattr(data, "scale", 1.0))
    skipped: list[tuple[str, str]] = []
    grains = load_grains(
        Path(str(data.path)),
        voxel_size=float(data.voxel_size),
        units=str(data.units),
        min_voxels=int(data.min_voxels),
        seed=int(data.seed),
        max_points=int(data.max_points),
        truth_meshes=Path(str(data.truth_meshes)) if getattr(data, "truth_meshes", None) else None,
        scale=scale,
        on_error=str(getattr(data, "on_error", "fail")),
        repair=str(getattr(data, "repair", "none")),
        skipped=skipped,
    )
    for g in grains:
        if data.source == "meshes" and g.mesh is None:
            raise ValueError(f"{data.path}: grain '{g.name}' is a point cloud, but data.source is 'meshes'")
    meta = {"data": str(data.name), "scale": scale, "skipped": [list(s) for s in skipped]}
    return GrainSet(grains=grains, source=str(data.path), units=str(data.units), meta=meta)

