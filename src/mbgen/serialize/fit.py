"""Metaball-Imaging fit of one grain or a batch of grains (paper Appendix A, SPEC §2).

hull preparation -> start (paper: random inside the hull; or interior seed) -> global stage (GA,
or an NLopt global algorithm) -> gradient search with anomaly cleaning -> level calibration ->
occupancy polish (an IoU surrogate, `mbgen.serialize.occupancy`) -> optional NLopt polish.
Every constant comes from conf/serializer/<name>.yaml; `fit_metaball` is the one-grain API.
"""

from __future__ import annotations

import abc
import concurrent.futures as cf
import copy
import dataclasses
import functools
import time
import zlib
from pathlib import Path
from typing import Any, Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from mbgen.config import SerializerConfig
from mbgen.metaball import Metaball
from mbgen.serialize.ga import GAParams, init_population, run_ga
from mbgen.serialize.gradient import GSParams, gradient_search, switch_off_stray_points
from mbgen.serialize.hull import Hull, prepare_hull
from mbgen.serialize.init import interior_seed, outward_normals
from mbgen.serialize.kernel import LOSSES, field_at_jit, population_fitness
from mbgen.serialize.metrics import fit_metrics
from mbgen.serialize.occupancy import (box_iou, far_count, occupancy_labels, occupancy_params, occupancy_polish,
                                       pool_area_weights)

__all__ = ["FitResult", "GLOBAL_OPTIMIZERS", "GlobalOptimizer", "serializer_config", "grain_id", "fit_hulls", "fit_grains", "fit_batches",
           "fit_error", "pad_result", "fit_metaball", "hull_from_config"]

CONF_DIR = Path(__file__).resolve().parents[1] / "conf" / "serializer"


@dataclasses.dataclass
class FitResult:
    """Result of `fit_metaball`.

    Attributes
    ----------
    metaball : Metaball
        The avatar in the input points' coordinates and units.
    metrics : dict of str -> float
        Fit report (see `mbgen.serialize.metrics.fit_metrics`) plus seconds and objective values.
    hull : Hull
        The prepared hull (fitting frame, translation, scale).
    history : dict of str -> ndarray
        Best GA fitness per generation ('ga') and GS loss per step ('gs').
    """

    metaball: Metaball
    metrics: dict
    hull: Hull
    history: dict


def serializer_config(name: str = "default", overrides: dict | None = None) -> SerializerConfig:
    """conf/serializer/<name>.yaml with `overrides` (nested dicts), composed and checked as in the app.

    Raises
    ------
    ValueError
        For an unknown config name, or an override that names no key or has the wrong type.
    """
    if not (CONF_DIR / f"{name}.yaml").exists():
        known = sorted(p.stem for p in CONF_DIR.glob("*.yaml"))
        raise ValueError(f"unknown serializer config '{name}'; known: {known}")
    return _composed(name, tuple(_dotted("serializer.", overrides or {})))


@functools.lru_cache(maxsize=64)
def _cached(name: str, dotted: tuple[str, ...]) -> SerializerConfig:
    from mbgen.config import compose, validate

    try:
        return validate(compose([f"serializer={name}", *dotted])).serializer
    except ValueError as exc:
        raise ValueError(f"serializer config '{name}': bad override ({exc})") from exc


def _composed(name: str, dotted: tuple[str, ...]) -> SerializerConfig:
    # composing runs Hydra (about a second); a fit in a loop asks for the same config again
    return copy.deepcopy(_cached(name, dotted))


def _dotted(prefix: str, overrides: dict) -> list[str]:
    """Nested overrides as Hydra's dotted ``key=value`` strings."""
    out = []
    for key, val in overrides.items():
        if isinstance(val, dict):
            out += _dotted(f"{prefix}{key}.", val)
        else:
            out.append(f"{prefix}{key}={_hydra_value(val)}")
    return out


def _hydra_value(val) -> str:
    if val is None:
        return "null"
    if isinstance(val, bool):
        return "true" if val else "false"
    if isinstance(val, (list, tuple)):
        return "[" + ",".join(_hydra_value(v) for v in val) + "]"
    return str(val)


def _params(cfg) -> tuple[GAParams, GSParams]:
    # the typed config's ga/gs blocks carry the NamedTuples' fields under the same names and types
    ga = GAParams(**{f: getattr(cfg.ga, f) for f in GAParams._fields})
    gs = GSParams(**{f: getattr(cfg.gs, f) for f in GSParams._fields})
    if gs.loss not in LOSSES:
        raise ValueError(f"serializer.gs.loss must be one of {', '.join(LOSSES)}; got '{gs.loss}'")
    if gs.optimizer not in ("sgd", "adam"):
        raise ValueError(f"serializer.gs.optimizer must be sgd or adam; got '{gs.optimizer}'")
    return ga, gs


def _bucket(x: int, base: int = 64) -> int:
    """Round up to base·2^j so that the jitted kernels compile for few distinct shapes."""
    b = base
    while b < x:
        b *= 2
    return b


def _stack(hulls: Sequence[Hull], m: int | None = None):
    """Pad hulls to a common m (zero-weight repeats) and facet count (always-true facets)."""
    m = max(max(h.m for h in hulls), m or 0)
    F = _bucket(max(len(h.equations) for h in hulls))
    H = np.zeros((len(hulls), m, 3), np.float32)
    w = np.zeros((len(hulls), m), np.float32)
    eq = np.tile(np.array([0, 0, 0, -1.0], np.float32), (len(hulls), F, 1))
    for i, h in enumerate(hulls):
        H[i, : h.m], w[i, : h.m] = h.points, 1.0
        H[i, h.m :] = h.points[0]
        eq[i, : len(h.equations)] = h.equations
    lo = np.stack([h.lo for h in hulls]).astype(np.float32)
    hi = np.stack([h.hi for h in hulls]).astype(np.float32)
    return jnp.asarray(H), jnp.asarray(w), jnp.asarray(eq), jnp.asarray(lo), jnp.asarray(hi)


def _level_factor(f, w):
    """Per grain 1 / (weighted median of f over H): scaling k by it puts half the hull points
    on each side of the surface. f is linear in k, so this is exact, and it removes the outward
    bias of the piecewise loss (Eq. 12 charges points outside the avatar more than points inside,
    so its optimum sits at median f ≈ 1.08 on the real stones, an avatar ~1.5 % of D too fat)."""
    f, w = np.asarray(f), np.asarray(w)
    out = np.empty(len(f), np.float32)
    for i in range(len(f)):
        sel = w[i] > 0
        out[i] = 1.0 / max(float(np.median(f[i, sel])), 1e-12)
    return jnp.asarray(out)


def _oriented_normals(hull: Hull):
    """The scan's own normals turned outward as a whole (scanners export either sign), or None."""
    return outward_normals(hull) if hull.normals is not None else None


def _stacked_normals(hulls, shape):
    """Outward unit normals of each hull's points, padded as `_stack` pads the points."""
    N = np.zeros(shape, np.float32)
    for i, h in enumerate(hulls):
        N[i, : h.m] = outward_normals(h)
        N[i, h.m :] = N[i, 0]
    return jnp.asarray(N)


def grain_id(name: str) -> int:
    """A grain's random-stream id from its name (CRC-32, 31 bits): the same in every batch and shard."""
    return zlib.crc32(str(name).encode()) & 0x7FFFFFFF


# ---------------------------------------------------------------------------------------------
# the global stage: one registry of optimizers


@dataclasses.dataclass
class GlobalStart:
    """What a global optimizer starts from, for G grains (fitting frame, padded by `_stack`).

    H, w: hull points (G, m, 3) and their weights (G, m); eq, lo, hi: hull facets and boxes;
    k0, c0: the start population (G, P, n) and (G, P, n, 3); keys: one PRNG key per grain;
    ids: the grains' random-stream ids (see `grain_id`).
    """

    hulls: list
    ids: list
    seed: int
    keys: Any
    H: Any
    w: Any
    eq: Any
    lo: Any
    hi: Any
    k0: Any
    c0: Any


class GlobalOptimizer(abc.ABC):
    """A global stage of the fit (serializer.optimizer.name): `search` returns per grain the best
    avatar (kb (G, n), cb (G, n, 3)), the best objective per iteration (hist (T,) or (T, G)) and the
    objective evaluations spent (evals, G ints). A new one is a subclass registered under a name
    plus a conf/serializer/<choice>.yaml that selects it."""

    @abc.abstractmethod
    def search(self, cfg: SerializerConfig, start: GlobalStart):
        """(kb, cb, hist, evals) for the grains of `start`."""


GLOBAL_OPTIMIZERS: dict[str, type[GlobalOptimizer]] = {}


def register_optimizer(name: str):
    """Class decorator: make a `GlobalOptimizer` selectable as ``serializer.optimizer.name=<name>``."""

    def add(cls):
        GLOBAL_OPTIMIZERS[name] = cls
        return cls

    return add


def global_optimizer(name: str) -> GlobalOptimizer:
    if name not in GLOBAL_OPTIMIZERS:
        raise ValueError(f"serializer.optimizer.name must be one of {', '.join(GLOBAL_OPTIMIZERS)}, got '{name}'")
    return GLOBAL_OPTIMIZERS[name]()


@register_optimizer("ga")
class GeneticAlgorithm(GlobalOptimizer):
    """The paper's GA (Appendix A.2), vectorised over grains."""

    def search(self, cfg, start):
        ga, _ = _params(cfg)
        G = len(start.hulls)
        evals = [ga.population * (1 + 2 * ga.generations)] * G  # initial population, then mutants + children
        if ga.generations > 0:
            kb, cb, hist = run_ga(start.keys, start.H, start.w, start.eq, start.lo, start.hi, start.k0, start.c0, ga)
        else:
            F = population_fitness(start.k0, start.c0, start.H, start.w, chunk=ga.chunk)
            i0 = jnp.argmin(F, axis=1)
            kb = jnp.take_along_axis(start.k0, i0[:, None, None], axis=1)[:, 0]
            cb = jnp.take_along_axis(start.c0, i0[:, None, None, None], axis=1)[:, 0]
            hist = jnp.min(F, axis=1)[None]
        return kb, cb, np.asarray(hist), evals


@register_optimizer("nlopt")
class NLoptGlobal(GlobalOptimizer):
    """An NLopt global algorithm (serializer.optimizer.algorithm), one grain at a time."""

    def search(self, cfg, start):
        from mbgen.serialize.nlopt_fit import nlopt_global

        o = cfg.optimizer
        ks, cs, hs, evals = [], [], [], []
        for i, h in enumerate(start.hulls):
            kk, cc, info = nlopt_global(
                h, n=int(cfg.n), algorithm=str(o.algorithm), local=str(o.local), maxeval=int(o.maxeval),
                maxtime=float(o.maxtime), k_max_factor=float(o.k_max_factor),
                k0=np.asarray(start.k0[i, 0]), c0=np.asarray(start.c0[i, 0]),
                seed=int(np.random.default_rng([start.seed, start.ids[i]]).integers(2**31)))
            ks.append(kk), cs.append(cc), hs.append(info["history"]), evals.append(int(info["evals"]))
        kb, cb = jnp.asarray(np.stack(ks), jnp.float32), jnp.asarray(np.stack(cs), jnp.float32)
        L = max(len(x) for x in hs)
        hist = np.stack([np.pad(x, (0, L - len(x)), mode="edge") for x in hs], axis=1)
        return kb, cb, hist, evals


# ---------------------------------------------------------------------------------------------
# the fit


def _in_background(fn, *args):
    """`fn(*args)` started on a thread of its own; returns its future.

    For host work (NumPy, SciPy) that can run while JAX computes: XLA releases the GIL while it
    runs, and on two cores its short fitting loops use the second core only in part. A pool per
    call, shut down at once: its one thread ends with its task (which runs to its end even when
    the caller stops waiting for it), and no pool is kept for a forked or spawned process to inherit.
    """
    pool = cf.ThreadPoolExecutor(1, thread_name_prefix="mbgen-host")
    try:
        return pool.submit(fn, *args)
    finally:
        pool.shutdown(wait=False)


def _occupancy_pools(hulls: Sequence[Hull], occ, seed: int, ids: Sequence[int]) -> list[tuple]:
    """The occupancy polish's labelled pools (q, y, signed distance) of each hull; grain i's from (seed, ids[i], 1)."""
    return [occupancy_labels(h, samples=occ.samples, band=occ.band, far_fraction=occ.far_fraction,
                             neighbours=occ.neighbours, rng=np.random.default_rng([seed, ids[i], 1]),
                             return_distance=True)
            for i, h in enumerate(hulls)]


def fit_hulls(hulls: Sequence[Hull], cfg: SerializerConfig, seed: int = 0, grain_ids: Sequence[int] | None = None,
              *, overlap: bool = True) -> list[dict]:
    """Fit G prepared hulls at once; returns per grain k (n,), centers (n, 3) in the fitting frame.

    Parameters
    ----------
    hulls : sequence of Hull
    cfg : SerializerConfig
    seed : int
        Root of every random choice.
    grain_ids : sequence of int or None
        Grain i draws its random numbers from (seed, grain_ids[i]) only, so its fit does not
        depend on which other grains share its batch (the stage passes `grain_id(name)`).
        Default 0, 1, ..., G − 1.
    overlap : bool
        Label the occupancy polish's points (`occupancy_labels`, host work) on a second thread
        while the seeds, the global stage and the gradient search run, instead of after them.
        The same labels either way; False is the benchmark's baseline (`mbgen.bench`).

    Returns
    -------
    list of dict with k, centers, F_ga (Eq. 10 after the global stage), F_gs (Eq. 10 of the result of the
    gradient search, calibration and occupancy polish),
    gs_fallback, evals (objective evaluations of the global stage), history_ga, history_gs (steps,).
    """
    ga, gs = _params(cfg)
    global_optimizer(str(cfg.optimizer.name))  # an unknown name fails before any work
    n = int(cfg.n)
    H, w, eq, lo, hi = _stack(hulls, int(cfg.m))
    G = len(hulls)
    ids = list(range(G)) if grain_ids is None else [int(i) for i in grain_ids]
    if len(ids) != G:
        raise ValueError(f"fit_hulls: {len(ids)} grain ids for {G} hulls")
    root = jax.random.PRNGKey(seed)
    pairs = [jax.random.split(jax.random.fold_in(root, i)) for i in ids]
    keys = [p[0] for p in pairs]
    k_ga = jnp.stack([p[1] for p in pairs])
    occ = occupancy_params(cfg.occupancy)
    # the labels need only the hulls: with `overlap` they are made while the fit runs
    # (~0.03 s of a ~0.45 s grain fitted alone, experiments/bench)
    pools = _in_background(_occupancy_pools, hulls, occ, seed, ids) if occ.steps > 0 and overlap else None
    pops = []
    for i, h in enumerate(hulls):
        sk = sc = None
        if cfg.init == "interior":
            sk, sc = interior_seed(h, n, grid=int(cfg.init_grid), rng=np.random.default_rng([seed, ids[i]]),
                                  edge_fraction=float(cfg.init_edge_fraction), edge_depth=float(cfg.init_edge_depth))
            sk, sc = jnp.asarray(sk, jnp.float32), jnp.asarray(sc, jnp.float32)
        elif cfg.init != "random":
            raise ValueError(f"serializer.init must be 'random' or 'interior', got '{cfg.init}'")
        pops.append(init_population(keys[i], eq[i], lo[i], hi[i], n, ga, sk, sc))
    k0 = jnp.stack([p[0] for p in pops])
    c0 = jnp.stack([p[1] for p in pops])
    start = GlobalStart(hulls=list(hulls), ids=ids, seed=seed, keys=k_ga, H=H, w=w, eq=eq, lo=lo, hi=hi, k0=k0, c0=c0)
    kb, cb, hist, evals = global_optimizer(str(cfg.optimizer.name)).search(cfg, start)
    F_ga = np.asarray(jnp.sum(w * (field_at_jit(kb, cb, H) - 1.0) ** 2, axis=-1))
    if gs.steps > 0 and gs.rounds > 0:
        N = None
        if gs.offset > 0:
            N = _stacked_normals(hulls, H.shape)
        kg, cg, hist_gs = gradient_search(kb, cb, H, w, eq, gs, N=N)
    else:
        kg, cg, hist_gs = switch_off_stray_points(kb, cb, eq), cb, jnp.zeros((0, G))
    # plain GD (the paper's) can blow up when a centre nears a hull point (the step ~ k/r^4):
    # cleaning then zeroes every k. An empty or non-finite avatar falls back to the GA's result.
    bad = ~(jnp.any(kg > 0, axis=1) & jnp.all(jnp.isfinite(kg), axis=1) & jnp.all(jnp.isfinite(cg), axis=(1, 2)))
    fallback = np.asarray(bad)
    if fallback.any():
        kg = jnp.where(bad[:, None], switch_off_stray_points(kb, cb, eq), kg)
        cg = jnp.where(bad[:, None, None], cb, cg)
    if bool(cfg.calibrate):
        kg = kg * _level_factor(field_at_jit(kg, cg, H), w)[:, None]
    if occ.steps > 0:
        # after the calibration: the occupancy loss sets the level itself
        QY = pools.result() if pools is not None else _occupancy_pools(hulls, occ, seed, ids)
        A_pool = area_t = None
        if occ.area_weight > 0:
            AW = [pool_area_weights(h, q, sd, band=occ.band, far_fraction=occ.far_fraction, width=occ.area_width)
                  for h, (q, _, sd) in zip(hulls, QY)]
            A_pool = jnp.asarray(np.stack([a for a, _ in AW]))
            area_t = jnp.asarray(np.array([t for _, t in AW], np.float32))
        okeys = jnp.stack([jax.random.fold_in(jax.random.fold_in(root, i), 1) for i in ids])
        Q, Y = jnp.asarray(np.stack([x[0] for x in QY])), jnp.asarray(np.stack([x[1] for x in QY]))
        Nm = None
        if occ.distance_weight > 0 or occ.normal_weight > 0:
            Nm = _stacked_normals(hulls, H.shape)
        ko, co, _ = occupancy_polish(kg, cg, Q, Y, H, w, okeys, occ, Nm, A_pool, area_t)
        ko = switch_off_stray_points(ko, co, eq)
        good = jnp.any(ko > 0, axis=1) & jnp.all(jnp.isfinite(ko), axis=1) & jnp.all(jnp.isfinite(co), axis=(1, 2))
        n_far = far_count(occ.samples, occ.far_fraction)
        if n_far > 0:
            # kept only where it raised the volume IoU estimated on the pool's uniform points: the
            # loss is a mean over a pool crowded near the surface, and from a start with few live
            # control points (an NLopt start) it traded a bloated solid away from the surface for a
            # closer surface (Ottawa-like grains: +47 % volume, IoU 0.86 -> 0.68;
            # experiments/serialize_ga_vs_nlopt/polish_guard.py)
            Qf, Yf = Q[:, -n_far:], Y[:, -n_far:]
            good = good & (box_iou(ko, co, Qf, Yf) >= box_iou(kg, cg, Qf, Yf))
        kg = jnp.where(good[:, None], ko, kg)
        cg = jnp.where(good[:, None, None], co, cg)
    F_gs = np.asarray(jnp.sum(w * (field_at_jit(kg, cg, H) - 1.0) ** 2, axis=-1))
    kg, cg, hist_gs = np.asarray(kg, np.float64), np.asarray(cg, np.float64), np.asarray(hist_gs)
    out = []
    for i, h in enumerate(hulls):
        k_i, c_i = kg[i], cg[i]
        if bool(cfg.optimizer.polish):
            from mbgen.serialize.nlopt_fit import nlopt_polish

            o = cfg.optimizer
            k_i, c_i = nlopt_polish(h, k_i, c_i, local=str(o.local), k_max_factor=float(o.k_max_factor),
                                    maxeval=int(o.polish_maxeval), loss=str(cfg.gs.loss))
        out.append(dict(k=k_i, centers=c_i, F_ga=float(F_ga[i]), F_gs=float(F_gs[i]), gs_fallback=bool(fallback[i]), evals=evals[i],
                        history_ga=hist[:, i] if hist.ndim == 2 else hist, history_gs=hist_gs[:, i]))
    return out


def hull_from_config(points, cfg: SerializerConfig, *, normals=None, seed: int = 0, name: str = "points") -> Hull:
    """`prepare_hull` with the serializer config's m, outlier removal and normalisation."""
    return prepare_hull(points, m=int(cfg.m), normals=normals, normalise=bool(cfg.normalise),
                        outlier_neighbours=int(cfg.outlier_neighbours), outlier_std=float(cfg.outlier_std),
                        hidden_views=int(cfg.hidden_views), hidden_gamma=float(cfg.hidden_gamma),
                        hidden_gap=float(cfg.hidden_gap), orient=bool(cfg.orient_normals), orient_neighbours=int(cfg.orient_neighbours),
                        orient_agree=float(cfg.orient_agree), orient_inward_max=float(cfg.orient_inward_max),
                        rng=seed, name=name)


def fit_grains(grains, scfg: SerializerConfig, *, seed: int = 0, pad_to: int | None = None) -> list[dict]:
    """Fit a batch of grains at once; returns per grain k, centers (fitting frame), hull frame, metrics.

    A grain's result depends on its points, its name (its random stream) and the settings, not
    on the other grains of the batch: the serialize stage and the experiments fit through this.
    With ``scfg.n == "auto"`` each grain gets the fewest control points that fit it within
    ``scfg.tolerance`` (`fit_error`), and every result is padded with k = 0 to ``scfg.n_max``.
    pad_to: with a fixed n and the GA, `fit_hulls` runs on that many hulls, the last one repeated
    (the copies get no hull building, fit report or result), so that a run's last, shorter batch has
    the batch size the full ones compiled (its facet bucket may still differ). Recompiling for it cost
    about 13 s on ottawa_100 (4 grains in 18 s against ~10 s per batch of 8), more than fitting the
    copies. Not under NLopt, whose global stage runs one grain at a time, nor with n=auto, whose
    rounds refit different subsets anyway.
    """
    if scfg.n != "auto":
        return _fit_fixed(grains, scfg, seed=seed, pad_to=pad_to)
    if not bool(scfg.metrics.features):
        raise ValueError("serializer.n=auto measures each fit's sphericity and area errors: it needs "
                         "serializer.metrics.features=true")
    n, pending, done = int(scfg.n_min), list(grains), {}
    tried = 0.0
    while pending:
        res = _fit_fixed(pending, dataclasses.replace(scfg, n=n), seed=seed)
        last = n >= int(scfg.n_max)
        keep = []
        for g, r in zip(pending, res):
            err = fit_error(r["metrics"])
            # seconds: what the grain cost over every n tried, not only the last
            r["metrics"].update(n=float(n), fit_error=err, seconds=r["metrics"]["seconds"] + tried)
            if err <= float(scfg.tolerance) or last:
                done[g.name] = r
            else:
                keep.append(g)
        tried += res[0]["metrics"]["seconds"] if res else 0.0
        pending, n = keep, min(2 * n, int(scfg.n_max))
    return [pad_result(done[g.name], int(scfg.n_max)) for g in grains]


def fit_error(metrics: dict) -> float:
    """The adaptive mode's stopping measure of one fit: max(|sphericity error|, |area error|)
    against the true solid; for a grain with no true solid (a point cloud), the cloud's
    95th-percentile distance to the avatar surface over the equivalent diameter. inf when the
    avatar could not be measured (no surface at the level), so a larger n is tried."""
    errs = [metrics.get("err_phi", np.nan), metrics.get("area_err", np.nan)]
    if np.all(np.isfinite(errs)):
        return float(np.max(np.abs(errs)))
    d = metrics.get("cloud_dist_p95", np.nan)
    return float(d) if np.isfinite(d) else float("inf")


def pad_result(r: dict, n: int) -> dict:
    """A fit result with k, centers padded to n control points (k = 0 at the grain's centroid,
    which adds nothing to the field); a result with n or more points is returned as it is."""
    k, c = np.asarray(r["k"]), np.asarray(r["centers"])
    extra = n - len(k)
    if extra <= 0:
        return r
    return {**r, "k": np.concatenate([k, np.zeros(extra, k.dtype)]),
            "centers": np.concatenate([c, np.zeros((extra, 3), c.dtype)])}


def fit_batches(batches, scfg: SerializerConfig, *, seed: int = 0, pad_to: int | None = None) -> Iterator[list[dict]]:
    """`fit_grains` of each batch in turn, yielded as each is done (the same results).

    With a fixed n, a batch's fit report (meshing, volume IoU, features: host work, ~30 % of a
    batch's time on the default data) is made on a second thread while the next batch is fitted.
    With n=auto the report decides which grains are refitted, so the batches run one after another.
    A batch is yielded once the next one has been fitted, so a caller that saves each batch saves
    it one batch late. Each grain's ``seconds`` is its batch's fit (hulls and `fit_hulls`) over its
    grains, as in `fit_grains`; the report is not in it, and the report of the batch before, on the
    other core, may slow it.
    """
    if scfg.n == "auto":
        for b in batches:
            yield fit_grains(b, scfg, seed=seed, pad_to=pad_to)
        return
    report = None
    for b in batches:
        fitted = _fit_batch(b, scfg, seed=seed, pad_to=pad_to)
        if report is not None:
            yield report.result()
        report = _in_background(_fit_reports, fitted, scfg)
    if report is not None:
        yield report.result()


def _fit_fixed(grains, scfg: SerializerConfig, *, seed: int = 0, pad_to: int | None = None) -> list[dict]:
    return _fit_reports(_fit_batch(grains, scfg, seed=seed, pad_to=pad_to), scfg)


def _fit_batch(grains, scfg: SerializerConfig, *, seed: int = 0, pad_to: int | None = None) -> tuple:
    """Hulls and `fit_hulls` of one batch at a fixed n: (grains, hulls, fits, seconds per grain)."""
    t0 = time.perf_counter()
    hulls = [hull_from_config(g.points, scfg, normals=g.normals, seed=seed, name=g.name) for g in grains]
    ids = [grain_id(g.name) for g in grains]
    # NLopt's global stage runs one grain at a time: copies there would cost a full search each
    extra = max(int(pad_to or 0) - len(hulls), 0) if str(scfg.optimizer.name) == "ga" else 0
    res = fit_hulls(hulls + hulls[-1:] * extra, scfg, seed=seed, grain_ids=ids + ids[-1:] * extra)[: len(hulls)]
    # seconds: the batch's time over its real grains (the copies' share is what padding cost them)
    per = (time.perf_counter() - t0) / len(grains)
    return grains, hulls, res, per


def _fit_reports(fitted: tuple, scfg: SerializerConfig) -> list[dict]:
    """Per grain of a `_fit_batch`: the avatar in the input frame and its fit report (`fit_metrics`)."""
    grains, hulls, res, per = fitted
    out = []
    for g, h, r in zip(grains, hulls, res):
        mb = _to_input_frame(h, r["k"], r["centers"])
        met = fit_metrics(mb, h.from_frame(h.points), normals=_oriented_normals(h), mesh=g.mesh,
                          resolution=int(scfg.metrics.resolution),
                          iou_grid=int(scfg.metrics.iou_grid), features=bool(scfg.metrics.features),
                          cloud=g.points, cloud_normals=g.normals, reconstruct=bool(scfg.metrics.reconstruct),
                          reconstruct_depth=int(scfg.metrics.reconstruct_depth),
                          reconstruct_box=float(scfg.metrics.reconstruct_box),
                          reconstruct_gap=float(scfg.metrics.reconstruct_gap), name=g.name)
        met.update(F_ga=r["F_ga"], F_gs=r["F_gs"], gs_fallback=float(r["gs_fallback"]), evals=float(r["evals"]), seconds=per,
                   n=float(scfg.n))
        out.append(dict(name=g.name, k=r["k"], centers=r["centers"], translation=h.translation, scale=h.scale,
                        metrics=met))
    return out


def _to_input_frame(h: Hull, k, c) -> Metaball:
    return Metaball(k=np.asarray(k) * h.scale**2, centers=h.from_frame(c))


def fit_metaball(
    points,
    *,
    n: int = 40,
    seed: int = 0,
    normals=None,
    mesh=None,
    config: str = "default",
    metrics: bool = True,
    **overrides: Any,
) -> FitResult:
    """Fit a metaball avatar to a grain's surface points (paper Appendix A).

    Parameters
    ----------
    points : array of shape (N, 3)
        Surface points in any length unit (not necessarily centred).
    n : int
        Control points (default 40).
    seed : int
        Seeds every random choice (subsampling, start, GA).
    normals : array of shape (N, 3) or None
        Outward normals at `points` (used by the interior initialisation).
    mesh : trimesh.Trimesh or None
        The closed true solid, for IoU and volume/area errors in the report.
    config : str
        Which conf/serializer/<config>.yaml (default, ga_paper, nlopt, ...).
    metrics : bool
        Compute the fit report (meshing + IoU; about a second).
    **overrides
        Config values, nested as dicts: ``ga={"generations": 50}``, ``m=1000``.

    Returns
    -------
    FitResult
        `.metaball` in the points' own coordinates and units; `.metrics` the fit report.

    References
    ----------
    Paper Eq. 7-12 and Algorithms 1-2.
    """
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool):
        raise ValueError(f"fit_metaball: n must be a whole number >= 1, got {n!r} (n='auto' is for fit_grains and the "
                         "serialize stage, which measure each fit against the grain's true solid)")
    cfg = serializer_config(config, {"n": int(n), **overrides})
    t0 = time.perf_counter()
    hull = hull_from_config(points, cfg, normals=normals, seed=seed)
    res = fit_hulls([hull], cfg, seed=seed)[0]
    seconds = time.perf_counter() - t0
    mb = _to_input_frame(hull, res["k"], res["centers"])
    rep = {"seconds": seconds, "F_ga": res["F_ga"], "F_gs": res["F_gs"], "gs_fallback": float(res["gs_fallback"])}
    if metrics:
        rep.update(fit_metrics(mb, hull.from_frame(hull.points), normals=_oriented_normals(hull), mesh=mesh,
                               resolution=int(cfg.metrics.resolution), iou_grid=int(cfg.metrics.iou_grid),
                               features=bool(cfg.metrics.features)))
    return FitResult(metaball=mb, metrics=rep, hull=hull,
                     history={"ga": res["history_ga"], "gs": res["history_gs"]})
