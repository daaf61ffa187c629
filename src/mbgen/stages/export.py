"""Stage `export`: the clones and/or parents as files a DEM code reads (`mbgen.io.export`)."""

from __future__ import annotations

from mbgen.config import AppConfig
from mbgen.io.export import FORMATS, export_avatars
from mbgen.metaball import AvatarSet

_SOURCES = {"clones": ("generate", "clones.npz"), "parents": ("serialize", "avatars.npz")}


def run(cfg: AppConfig, ctx) -> dict[str, float]:
    """Write the clones (and/or parents) in each configured format.

    Reads ``generate/clones.npz`` (``export.which: clones``), ``serialize/avatars.npz``
    (``parents``) or both; writes ``export/<which>/<format>/``. `export.format` is one format or a
    list of them; `export.select` picks a subset, `export.units` the length unit (SI by default). The
    per-export manifests are logged as artefacts (not the meshes: a thousand
    clones' meshes would swamp the tracking store).
    """
    ec = cfg.export
    which = ["clones", "parents"] if ec.which == "both" else [str(ec.which)]
    for w in which:
        if w not in _SOURCES:
            raise ValueError(f"export.which='{ec.which}' is not one of clones, parents, both")
    formats = [str(ec.format)] if isinstance(ec.format, str) else [str(f) for f in ec.format]
    for f in formats:  # before any work, so a typo in the second format costs nothing
        if f.lower() not in FORMATS:
            raise ValueError(f"export.format '{f}' is unknown; choose one of {', '.join(FORMATS)}")
    sel = ec.select
    select = {
        "first": None if sel.first is None else int(sel.first),
        "indices": None if sel.indices is None else [int(i) for i in sel.indices],
        "feature": None if sel.feature is None else str(sel.feature),
        "range": None if sel.range is None else [float(v) for v in sel.range],
    }
    metrics: dict[str, float] = {}
    for w in which:
        avatars = AvatarSet.load(ctx.artefact(*_SOURCES[w]))
        for f in formats:
            folder = ctx.stage_dir / w / f.lower()
            manifest = export_avatars(
                avatars, folder, format=f, units=str(ec.units), density=float(ec.density), frame=str(ec.frame),
                resolution=int(ec.resolution), overwrite=bool(ec.overwrite), select=select,
                size_bins=int(ec.size_bins), sdf_cells=int(ec.sdf.cells), sdf_padding=int(ec.sdf.padding),
                clump_cells=int(ec.clump.cells), clump_check_cells=int(ec.clump.check_cells),
                clump_max_error=float(ec.clump.max_volume_error),
                clump_max_inertia_error=float(ec.clump.max_inertia_error),
                clump_min_iou=float(ec.clump.min_iou),
                clump_max_spheres=int(ec.clump.max_spheres), liggghts_atom_type=int(ec.liggghts.atom_type),
                liggghts_ntry=int(ec.liggghts.ntry), yade_discretization=int(ec.yade.discretization),
                lsdem_cells=int(ec.lsdem.cells), lsdem_padding=int(ec.lsdem.padding),
                lsdem_points=int(ec.lsdem.points),
                lsdem_contact=(float(ec.lsdem.kn), float(ec.lsdem.ks), float(ec.lsdem.mu)),
                seed=int(cfg.seed), progress=bool(cfg.progress),
            )
            ctx.log_artifact(folder / "export.json", f"export/{w}/{f.lower()}")
            for key, val in manifest["summary"].items():
                metrics[f"{w}/{f.lower()}/{key}"] = float(val)
    return metrics
