"""Fit quality of an avatar against its grain (SPEC §2 'fit quality per grain').

The true solid's occupancy on a grid is found by exact ray parity along z: every triangle is
projected on the xy-plane, each grid column whose centre falls in the projection gets the
crossing height, and a grid node is inside when an odd number of crossings lie below it. This is
the inside test of a closed mesh, not a fill of surface voxels (which inflates thin solids).
Hand-written because trimesh's `contains` (ray queries through rtree) ran out of memory on a
63k-face stone with a 38k-point grid on this machine, and this is O(faces + grid).
"""

from __future__ import annotations

import logging

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from mbgen.features import FEATURES, shape_features
from mbgen.metaball import Metaball

log = logging.getLogger(__name__)

__all__ = ["FEATURE_ERRORS", "CLOUD_METRICS", "RECON_METRICS", "mesh_occupancy", "feature_errors", "cloud_agreement",
           "recon_errors", "fit_metrics", "fit_summary_markdown", "poor_fits"]

# relative signed error of each shape feature of the avatar against the true solid: err_<key>
FEATURE_ERRORS: tuple[str, ...] = tuple(f"err_{key}" for key in FEATURES)
# agreement with the scanned cloud itself, for grains with no true solid (and with one, too)
CLOUD_METRICS: tuple[str, ...] = ("cloud_dist_mean", "cloud_dist_p95", "normal_cos")
# for grains with no true solid: the avatar's area, volume and sphericity against a screened Poisson
# reconstruction of the whole scanned cloud (`mbgen.serialize.recon`; NaN without pymeshlab), and
# recon_gap, the share of the reconstruction's area that bridges holes of the scan
RECON_METRICS: tuple[str, ...] = ("recon_err_A", "recon_err_V", "recon_err_phi", "recon_gap")


def mesh_occupancy(mesh: trimesh.Trimesh, origin, spacing: float, shape) -> np.ndarray:
    """Boolean occupancy of a closed mesh at grid nodes origin + spacing * (i, j, l).

    Parameters
    ----------
    mesh : closed trimesh.Trimesh
    origin : (3,) ; spacing : float ; shape : (nx, ny, nz)

    Returns
    -------
    ndarray of bool, shape `shape`
    """
    nx, ny, nz = shape
    origin = np.asarray(origin, dtype=np.float64)
    tri = mesh.triangles  # (F, 3, 3)
    # grid coordinates of the triangle vertices; columns sit at integer (i, j)
    g = (tri - origin) / spacing
    x, y = g[..., 0], g[..., 1]
    i0 = np.clip(np.ceil(x.min(axis=1)), 0, nx).astype(np.int64)
    i1 = np.clip(np.floor(x.max(axis=1)), -1, nx - 1).astype(np.int64)
    j0 = np.clip(np.ceil(y.min(axis=1)), 0, ny).astype(np.int64)
    j1 = np.clip(np.floor(y.max(axis=1)), -1, ny - 1).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    cnt = ni * nj
    f = np.repeat(np.arange(len(tri)), cnt)
    if len(f) == 0:
        return np.zeros(shape, dtype=bool)
    local = np.arange(len(f)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    ci = i0[f] + local // nj[f]
    cj = j0[f] + local % nj[f]
    # 2-D barycentric coordinates of the column centre in the projected triangle
    a, b, c = g[f, 0], g[f, 1], g[f, 2]
    v0, v1 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    p = np.stack([ci, cj], axis=1) - a[:, :2]
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (p[:, 0] * v1[:, 1] - v1[:, 0] * p[:, 1]) / den
        v = (v0[:, 0] * p[:, 1] - p[:, 0] * v0[:, 1]) / den
        hit = (den != 0) & (u >= 0) & (v >= 0) & (u + v <= 1)
        z = a[:, 2] + u * (b[:, 2] - a[:, 2]) + v * (c[:, 2] - a[:, 2])
    ci, cj, z = ci[hit], cj[hit], z[hit]
    # crossings below each node: count per column of crossings with z < node height
    occ = np.zeros(shape, dtype=np.int32)
    zi = np.clip(np.floor(z).astype(np.int64) + 1, 0, nz)
    keep = zi < nz
    np.add.at(occ, (ci[keep], cj[keep], zi[keep]), 1)
    return (np.cumsum(occ, axis=2) % 2).astype(bool)


def feature_errors(avatar: trimesh.Trimesh, truth: trimesh.Trimesh, **options) -> dict[str, float]:
    """Relative signed error of each shape feature of `avatar` against `truth`: err_A, err_V, ...

    Both are closed meshes in the same units; `options` go to `mbgen.shape_features` for both, so
    the two are measured alike. err_phi = +0.05 means the avatar is 5 % more spherical.
    """
    fa = shape_features(avatar, **options)
    ft = shape_features(truth, **options)
    return {f"err_{key}": float(fa[key] / ft[key] - 1.0) for key in FEATURES}


def cloud_agreement(metaball: Metaball, points, normals=None, *, surface: np.ndarray, d_eq: float) -> dict[str, float]:
    """How well the avatar's surface follows the scanned points themselves (no true solid needed).

    Parameters
    ----------
    metaball : Metaball
    points : ndarray of shape (m, 3)
        The scanned surface points (input units).
    normals : ndarray of shape (m, 3) or None
        Their outward unit normals; without them normal_cos is NaN.
    surface : ndarray of shape (s, 3)
        Dense samples of the avatar's surface.
    d_eq : float
        Length the distances are divided by (the grain's equivalent diameter).

    Returns
    -------
    dict with cloud_dist_mean and cloud_dist_p95 (point -> avatar surface distance / d_eq) and
    normal_cos (mean |cosine| between each point's normal and the avatar's normal there,
    grad f / |grad f|; 1 is perfect agreement). The sign is left out: scanners export normals of
    either sign, even within one cloud (eesd stone 1: 64 % point outward), which says nothing of
    the fit.
    """
    points = np.asarray(points, dtype=np.float64)
    d, _ = cKDTree(surface).query(points, workers=-1)
    out = {"cloud_dist_mean": float(d.mean() / d_eq), "cloud_dist_p95": float(np.percentile(d, 95) / d_eq),
           "normal_cos": float("nan")}
    if normals is not None:
        g = np.asarray(metaball.gradient(points), dtype=np.float64)
        g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)
        n = np.asarray(normals, dtype=np.float64)
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        out["normal_cos"] = float(np.mean(np.abs(np.sum(g * n, axis=1))))
    return out


def recon_errors(avatar: trimesh.Trimesh, cloud, cloud_normals=None, *, depth: int = 8, box: float = 1.5,
                 gap_spacings: float = 5.0, name: str = "points", **options) -> dict[str, float]:
    """recon_err_A, recon_err_V, recon_err_phi: the avatar's area, volume and sphericity relative to
    those of the scanned cloud's screened Poisson reconstruction (`mbgen.serialize.recon`), minus 1;
    recon_gap: the share of the reconstruction's area farther than `gap_spacings` point spacings
    from the cloud (`unsupported_share`), which says how much of it is the library's guess.

    NaN (with the reason logged once) when pymeshlab is absent, or when the reconstruction or its
    features fail; `options` go to `mbgen.shape_features` for both meshes.
    """
    from mbgen.serialize.recon import ReconstructionUnavailable, reconstruct_cloud, unsupported_share

    out = {key: float("nan") for key in RECON_METRICS}
    try:
        rec = reconstruct_cloud(cloud, cloud_normals, depth=depth, box=box, name=name)
        fa, fr = shape_features(avatar, **options), shape_features(rec, **options)
    except ReconstructionUnavailable as e:
        _warn_once(str(e))
        return out
    except ValueError as e:  # a cloud Poisson cannot close, or a mesh the feature code refuses
        log.warning("%s: no cloud reconstruction for the fit report: %s", name, e)
        return out
    out.update(recon_err_A=float(fa["A"] / fr["A"] - 1.0), recon_err_V=float(fa["V"] / fr["V"] - 1.0),
               recon_err_phi=float(fa["phi"] / fr["phi"] - 1.0),
               recon_gap=unsupported_share(rec, cloud, spacings=gap_spacings))
    return out


_WARNED: set[str] = set()


def _warn_once(msg: str) -> None:
    if msg not in _WARNED:
        _WARNED.add(msg)
        log.warning("%s; the recon_* columns of the fit report are NaN", msg)


def fit_metrics(
    metaball: Metaball,
    points: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    mesh: trimesh.Trimesh | None = None,
    cloud: np.ndarray | None = None,
    cloud_normals: np.ndarray | None = None,
    reconstruct: bool = False,
    reconstruct_depth: int = 8,
    reconstruct_box: float = 1.5,
    reconstruct_gap: float = 5.0,
    name: str = "points",
    resolution: int = 48,
    iou_grid: int = 64,
    features: bool = True,
    feature_options: dict | None = None,
) -> dict[str, float]:
    """Fit report of one avatar (input units).

    Parameters
    ----------
    metaball : Metaball
        The avatar in the points' coordinates.
    points : ndarray of shape (m, 3)
        Hull points the avatar was fitted to.
    normals : ndarray of shape (m, 3) or None
        Outward normals at `points`, for the normal agreement.
    mesh : closed trimesh.Trimesh or None
        The true solid (its outer shell, outward wound: `mbgen.io.grains.outer_shell`); without it
        IoU, volume/area errors and the feature errors are NaN.
    resolution : int
        Marching-cubes resolution of the avatar mesh (area, volume, surface distance).
    iou_grid : int
        Grid nodes along the longest side of the joint box for the volume IoU.
    features : bool
        Also report the relative error of every shape feature against the true solid
        (`feature_errors`; about 0.3 s per grain, a few seconds for a 80k-face scan).
    feature_options : dict or None
        Keyword options of `mbgen.shape_features` for those (directions, scanlines, ...).
    cloud, cloud_normals : ndarray of shape (M, 3) or None
        The grain's whole scanned cloud and its normals (of either sign), for the reconstruction.
    reconstruct : bool
        For a grain with no true solid (`mesh` None) and a `cloud`, also report `RECON_METRICS`
        against a screened Poisson reconstruction of the cloud at octree depth `reconstruct_depth`
        in a box `reconstruct_box` times the cloud's,
        with recon_gap measured at `reconstruct_gap` point spacings (`recon_errors`; 3–7 s per
        stone of 5–19k points, needs pymeshlab).
    name : str
        The grain, for messages.

    Returns
    -------
    dict with rms (RMS of f − 1 on H), iou, vol_err, area_err (relative, signed),
    dist_mean, dist_max (symmetric surface distance / equivalent diameter), active (k > 0 count),
    err_<feature> for each of `mbgen.features.FEATURES` (NaN without a true solid or with
    features=False), and `CLOUD_METRICS` against the points.
    """
    points = np.asarray(points, dtype=np.float64)
    k, c = np.asarray(metaball.k, np.float64), np.asarray(metaball.centers, np.float64)
    f = np.asarray(metaball.field(points))
    out = {"rms": float(np.sqrt(np.mean((f - 1.0) ** 2))), "active": float(np.sum(k > 0))}
    nan = float("nan")
    out.update({key: nan for key in (*FEATURE_ERRORS, *CLOUD_METRICS, *RECON_METRICS)})
    try:
        am = metaball.mesh(resolution)
    except ValueError:
        return {**out, "iou": 0.0 if mesh is not None else nan, "vol_err": nan, "area_err": nan,
                "dist_mean": nan, "dist_max": nan}
    if mesh is not None:
        if mesh.volume < 0:  # inward-wound: same solid, flipped faces
            mesh = mesh.copy()
            mesh.invert()
        lo = np.minimum(mesh.bounds[0], am.bounds[0])
        hi = np.maximum(mesh.bounds[1], am.bounds[1])
        h = float((hi - lo).max()) / (iou_grid - 1)
        shape = tuple(int(np.ceil((hi[i] - lo[i]) / h)) + 2 for i in range(3))
        # an irrational sub-cell offset keeps grid columns off mesh edges and vertices
        origin = lo - h * np.array([0.5 / np.sqrt(2), 0.5 / np.sqrt(3), 0.5])
        true = mesh_occupancy(mesh, origin, h, shape)
        axes = [origin[i] + h * np.arange(shape[i]) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        av = np.asarray(Metaball(k, c).field(grid)).reshape(shape) >= 1.0
        union = np.sum(true | av)
        out["iou"] = float(np.sum(true & av) / union) if union else nan
        out["vol_err"] = float(am.volume / mesh.volume - 1.0)
        out["area_err"] = float(am.area / mesh.area - 1.0)
        ref_pts = trimesh.sample.sample_surface(mesh, max(4 * len(points), 10000), seed=0)[0]
        vol = float(mesh.volume)
    else:
        out.update(iou=nan, vol_err=nan, area_err=nan)
        ref_pts, vol = points, float(am.volume)
    d_eq = (6.0 * vol / np.pi) ** (1.0 / 3.0)
    av_pts = np.concatenate([am.vertices, trimesh.sample.sample_surface(am, max(2 * len(points), 5000), seed=0)[0]])
    d1, _ = cKDTree(av_pts).query(ref_pts, workers=-1)
    d2, _ = cKDTree(ref_pts).query(am.vertices, workers=-1)
    d = np.concatenate([d1, d2])
    out["dist_mean"] = float(d.mean() / d_eq)
    out["dist_max"] = float(d.max() / d_eq)
    out.update(cloud_agreement(metaball, points, normals, surface=av_pts, d_eq=d_eq))
    if mesh is not None and features:
        try:
            out.update(feature_errors(am, mesh, **(feature_options or {})))
        except ValueError:  # an avatar mesh the feature code refuses (non-manifold) keeps NaN
            pass
    if mesh is None and reconstruct and cloud is not None:
        out.update(recon_errors(am, cloud, cloud_normals, depth=reconstruct_depth, box=reconstruct_box,
                                gap_spacings=reconstruct_gap, name=name, **(feature_options or {})))
    return out


def poor_fits(names, metrics: dict[str, np.ndarray], *, cloud_p95: float, iou: float) -> dict[str, str]:
    """Grains fitted worse than the thresholds, each with why: {name: "IoU 0.87; cloud p95 8.6 % of D_eq"}.

    A grain is named when its volume IoU against the true solid is below `iou`, or when the cloud's
    95th-percentile distance to the avatar surface over the equivalent diameter exceeds `cloud_p95`.
    """
    out = {}
    for i, name in enumerate(names):
        why = []
        v = float(metrics["iou"][i])
        if np.isfinite(v) and v < iou:
            why.append(f"IoU {v:.3f} < {iou:g}")
        d = float(metrics["cloud_dist_p95"][i])
        if np.isfinite(d) and d > cloud_p95:
            why.append(f"cloud p95 distance {100 * d:.1f} % of D_eq > {100 * cloud_p95:g} %")
        if why:
            out[str(name)] = "; ".join(why)
    return out


def fit_summary_markdown(metrics: dict[str, np.ndarray], notes: dict[str, str] | None = None,
                         poor: dict[str, str] | None = None) -> str:
    """The fit report's medians over grains as Markdown (the run summary's "Fit" section).

    Parameters
    ----------
    metrics : dict of str -> ndarray of shape (N,)
        Per-grain `fit_metrics` columns (NaN where a grain has no true solid).
    notes : dict of grain name -> str, optional
        What was done to each true solid's file (`mbgen.io.grains.outer_shell`); listed when not "".
    poor : dict of grain name -> str, optional
        Grains fitted worse than the thresholds (`poor_fits`), listed with why.
    """
    from mbgen.features import feature_label

    iou = metrics["iou"][np.isfinite(metrics["iou"])]
    n = len(metrics["rms"])
    lines = [f"{len(iou)} of {n} grains have a true solid (closed mesh, outer shell)."]
    if len(iou):
        lines += ["", f"Volume IoU: median {np.median(iou):.3f}, p10 {np.percentile(iou, 10):.3f}, min {iou.min():.3f}.",
                  "", "| feature | median error | median abs. error | worst |", "|---|---|---|---|"]
        for key in FEATURES:
            v = metrics[f"err_{key}"][np.isfinite(metrics[f"err_{key}"])]
            if len(v):
                worst = v[np.argmax(np.abs(v))]
                lines.append(f"| {feature_label(key)} | {100 * np.median(v):+.1f} % | {100 * np.median(np.abs(v)):.1f} % "
                             f"| {100 * worst:+.1f} % |")
    d = metrics["cloud_dist_mean"][np.isfinite(metrics["cloud_dist_mean"])]
    c = metrics["normal_cos"][np.isfinite(metrics["normal_cos"])]
    if len(d):
        lines += ["", f"Against the scanned points ({len(d)} grains): median distance to the avatar surface "
                  f"{100 * np.median(d):.2f} % of the equivalent diameter"
                  + (f", median normal agreement |cos| {np.median(c):.3f}" if len(c) else "") + "."]
    rp = metrics.get("recon_err_phi", np.array([]))
    ra = metrics.get("recon_err_A", np.array([]))
    gap = metrics.get("recon_gap", np.array([]))
    ok = np.isfinite(rp) & np.isfinite(ra) if len(rp) and len(ra) else np.array([], bool)
    if ok.any():
        lines += ["", f"Against a screened Poisson reconstruction of the cloud ({int(ok.sum())} grains with no true "
                  f"solid): median sphericity error {100 * np.median(rp[ok]):+.1f} % (abs. {100 * np.median(np.abs(rp[ok])):.1f} %), "
                  f"median area error {100 * np.median(ra[ok]):+.1f} % (abs. {100 * np.median(np.abs(ra[ok])):.1f} %)"
                  + (f"; largest share of a reconstruction bridging holes of its scan {100 * np.nanmax(gap[ok]):.1f} %"
                     if len(gap) and np.isfinite(gap[ok]).any() else "") + "."]
    ns = metrics.get("n", np.array([]))
    ns = ns[np.isfinite(ns)]
    if len(ns) and ns.min() != ns.max():  # serializer.n=auto
        vals, counts = np.unique(ns.astype(int), return_counts=True)
        lines += ["", "Control points per grain (n=auto): " + ", ".join(f"n = {v}: {c}" for v, c in zip(vals, counts))
                  + f"; median {np.median(ns):g}."]
    if poor:
        lines += ["", f"Poorest fits ({len(poor)} of {n} grains; check their scans): "
                  + "; ".join(f"{a}: {b}" for a, b in poor.items()) + "."]
    changed = {a: b for a, b in (notes or {}).items() if b}
    if changed:
        lines += ["", "True solids as read: " + "; ".join(f"{a}: {b}" for a, b in changed.items()) + "."]
    return "\n".join(lines) + "\n"
