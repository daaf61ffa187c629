"""The `generate` stage: new avatars from the trained style-learner (paper §2.3, §3.4; SPEC §4).

* sampling: z ~ N(0, I) → decoder → standardisation undone → anomaly cleaning (k < 0 → 0) →
  validity check (the solid is not empty at the check grid; optionally one connected piece);
* latent arithmetic: noise around a parent, interpolation between two parents, and
  addition/subtraction z₃ + w (z₁ − z₂), each written as avatars, STL meshes and a picture strip;
* targeted generation: clones whose shape features fall in requested ranges, drawn along an
  attribute direction in latent space (mean latent of parents high in the feature minus those
  low in it) and kept by rejection, with the acceptance rate reported.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Mapping, Sequence

import jax
import numpy as np
from scipy import ndimage

from mbgen.features import feature_key
from mbgen.metaball import AvatarSet, Metaball, grid_mesh, occupied_box, radius_field_on_grid
from mbgen.io.files import atomic_write

log = logging.getLogger(__name__)

__all__ = [
    "clip_negative_weights",
    "check_solids",
    "reject_copies",
    "sample_latents",
    "decode_latents",
    "noise_latents",
    "interpolate_latents",
    "add_latents",
    "attribute_direction",
    "targeted_generation",
    "run_generate",
]

def clip_negative_weights(desc: np.ndarray) -> np.ndarray:
    """k < 0 → 0 (a negative weight would carve the solid; SPEC §4); desc (N, n, 4), copied."""
    desc = np.array(desc, dtype=np.float32, copy=True)
    desc[..., 0] = np.maximum(desc[..., 0], 0.0)
    return desc


def sample_latents(key: jax.Array, count: int, latent: int) -> np.ndarray:
    """z ~ N(0, I), shape (count, latent)."""
    return np.asarray(jax.random.normal(key, (int(count), int(latent))))


def decode_latents(model, standardizer, z, reach=None, cond=None) -> np.ndarray:
    """Latents (N, latent) → anomaly-cleaned descriptors (N, n, 4).

    Physical units for a joint model; a size-factored model needs `reach` (N,) for physical
    units and gives unit-reach shapes without it; a conditional model needs `cond` (N, C)
    (see `mbgen.vae.train.decode`).
    """
    from mbgen.vae.train import decode

    return clip_negative_weights(decode(model, standardizer, z, reach, cond))


def sample_factors(standardizer, key: jax.Array, count: int):
    """What a clone draws beside z: (reach (count,) or None for a joint model, conditions (count, C)
    or None for an unconditional one), from the parents' fitted distributions."""
    reach = None if standardizer.size == "joint" else standardizer.sample_reach(jax.random.fold_in(key, 1), count)
    cond = standardizer.sample_conditions(jax.random.fold_in(key, 2), count) if standardizer.condition_dim else None
    return reach, cond


def reject_copies(desc, parent_desc, copy_factor: float) -> np.ndarray:
    """Which avatars (N, n, 4) copy a parent's shape: nearer a parent (`mbgen.compare.nearest_shapes`,
    size ignored) than `copy_factor` times the parents' median nearest-other-parent distance."""
    from mbgen.compare import nearest_shapes

    dist, median = nearest_shapes(AvatarSet.from_descriptors(desc), AvatarSet.from_descriptors(parent_desc))
    return dist < copy_factor * median


def sized(standardizer, log_reach) -> np.ndarray | None:
    """Reaches exp(log_reach) for a size-factored model, None for a joint one (decode's `reach`)."""
    return None if standardizer.size == "joint" else np.exp(np.asarray(log_reach, dtype=np.float64)).reshape(-1)


def noise_latents(z, sigmas: Sequence[float], key: jax.Array) -> np.ndarray:
    """z + δ with δ ~ N(0, σ² I), one row per σ (paper Fig. 4); z (latent,) → (len(sigmas), latent)."""
    z = np.asarray(z)
    eps = np.asarray(jax.random.normal(key, (len(sigmas), z.shape[-1])))
    return z[None] + np.asarray(sigmas, dtype=np.float32)[:, None] * eps


def interpolate_latents(z1, z2, alphas: Sequence[float]) -> np.ndarray:
    """z₁ + α (z₂ − z₁), one row per α (paper Fig. 5)."""
    a = np.asarray(alphas, dtype=np.float32)[:, None]
    return np.asarray(z1)[None] + a * (np.asarray(z2) - np.asarray(z1))[None]


def add_latents(z1, z2, z3, weights: Sequence[float]) -> np.ndarray:
    """z₃ + w (z₁ − z₂), one row per w (paper Fig. 6)."""
    w = np.asarray(weights, dtype=np.float32)[:, None]
    return np.asarray(z3)[None] + w * (np.asarray(z1) - np.asarray(z2))[None]


# ---------------------------------------------------------------------------------------------
# validity and features on a grid of the solid


def solid_grids(desc, *, resolution: int = 24, coarse: int = 16):
    """f^(-1/2) of each avatar on a cube grid fitted to its solid, in two fixed-size passes.

    Any point of the solid lies within √(Σk) of some control point, which bounds the coarse pass
    (`coarse` nodes a side); the coarse pass's occupied cells (plus one) bound the fine pass of
    `resolution` cells. Both passes are `mbgen.metaball.radius_field_on_grid`, the evaluation
    `mesh_metaball` meshes, on grids of fixed node counts, so every avatar's check costs the same.

    Parameters
    ----------
    desc : ndarray of shape (N, n, 4)

    Returns
    -------
    values : ndarray of shape (N, r, r, r), r = resolution + 4
        f^(-1/2); the solid is values ≤ 1.
    origin : ndarray of shape (N, 3)
    spacing : ndarray of shape (N,)
    """
    desc = np.asarray(desc, np.float32)
    N = len(desc)
    k, c = desc[..., 0], desc[..., 1:]
    active = k > 0
    big = np.float32(1e30)
    lo = np.where(active[..., None], c, big).min(axis=1)
    hi = np.where(active[..., None], c, -big).max(axis=1)
    none = ~active.any(axis=1)
    lo[none], hi[none] = -1.0, 1.0
    reach = np.sqrt(np.maximum(k.sum(axis=1), 1e-12))[:, None]
    lo, hi = lo - reach, hi + reach
    h = (hi - lo).max(axis=1) / (coarse - 1)
    r = resolution + 4
    values = np.full((N, r, r, r), np.inf, np.float32)
    origin = np.empty((N, 3), np.float32)
    spacing = np.empty(N, np.float32)
    for i in range(N):
        box = None
        if not none[i]:
            box = occupied_box(radius_field_on_grid(k[i], c[i], lo[i], h[i], (coarse,) * 3), lo[i], h[i])
        a, b = box if box is not None else (lo[i], lo[i] + h[i] * (coarse - 1))
        step = float((b - a).max()) / resolution
        centre = 0.5 * (a + b)
        # an off-node shift keeps grid nodes off the surface of symmetric solids, where
        # marching cubes would emit degenerate triangles and leave holes after cleaning
        origin[i] = centre - step * ((r - 1) / 2.0 - 0.371)
        spacing[i] = step
        if not none[i]:
            values[i] = radius_field_on_grid(k[i], c[i], origin[i], spacing[i], (r,) * 3)
    return values, origin, spacing


def check_solids(desc, *, resolution: int = 24, coarse: int = 16, max_pieces: int | None = 1):
    """Which avatars are valid solids; desc (N, n, 4).

    Returns
    -------
    valid : ndarray of bool, shape (N,)
    reasons : dict with counts of "empty" (no control point with k > 0, or no grid node inside at
        this resolution) and "pieces" (more connected pieces than `max_pieces`, 26-connected voxels)
    grids : (values, origin, spacing) from `solid_grids`, for meshing without re-evaluation
    """
    values, origin, spacing = solid_grids(desc, resolution=resolution, coarse=coarse)
    inside = values <= 1.0
    empty = ~inside.reshape(len(inside), -1).any(axis=1)
    pieces = np.zeros(len(desc), bool)
    if max_pieces is not None:
        structure = np.ones((3, 3, 3), bool)
        for i in np.flatnonzero(~empty):
            _, count = ndimage.label(inside[i], structure=structure)
            pieces[i] = count > int(max_pieces)
    valid = ~empty & ~pieces
    return valid, {"empty": int(empty.sum()), "pieces": int(pieces.sum())}, (values, origin, spacing)


def _feature_table(desc, names, *, resolution, coarse, max_pieces):
    from mbgen.features import shape_features

    valid, _, (vals, org, sp) = check_solids(desc, resolution=resolution, coarse=coarse, max_pieces=max_pieces)
    table = np.full((len(desc), len(names)), np.nan)
    for i in np.flatnonzero(valid):
        try:
            feats = shape_features(grid_mesh(vals[i], org[i], sp[i]))
        except ValueError:  # a candidate whose mesh cannot be measured (e.g. not closed) is not accepted
            valid[i] = False
            continue
        table[i] = [feats[n] for n in names]
    return valid, table


def _feature_ranges(ranges: Mapping) -> dict[str, tuple[float, float]]:
    """{feature key or alias: [low, high]} → {registry key: (low, high)}, checked."""
    out = {}
    for key, rng in ranges.items():
        where = f"generate.targeted.ranges.{key}"
        lo, hi = (float(x) for x in rng)
        if not lo <= hi:
            raise ValueError(f"{where}: need [low, high] with low <= high, got {list(rng)}")
        name = feature_key(key, where)
        if name in out:
            raise ValueError(f"{where}: feature '{name}' is given twice (by its key and an alias)")
        out[name] = (lo, hi)
    return out


def attribute_direction(mu, values, quantile: float = 0.25) -> np.ndarray:
    """Mean latent of parents with the feature in the top `quantile` minus those in the bottom one.

    mu (N, latent), values (N,) → (latent,). Parents with NaN feature values are left out.
    """
    ok = np.isfinite(values)
    mu, values = np.asarray(mu)[ok], np.asarray(values)[ok]
    if len(values) < 2:
        raise ValueError("attribute direction needs at least 2 parents with a valid feature value")
    lo_cut, hi_cut = np.quantile(values, [quantile, 1 - quantile])
    high, low = mu[values >= hi_cut], mu[values <= lo_cut]
    return high.mean(axis=0) - low.mean(axis=0)


def targeted_generation(model, standardizer, key, ranges: Mapping, *, parent_mu, parent_desc, count, max_candidates,
                        batch, strength, quantile, resolution, coarse, max_pieces):
    """Clones whose features lie in `ranges`, drawn along attribute directions and kept by rejection.

    Candidates are z = ε + strength · Σ_f s_f d_f with ε ~ N(0, I), d_f the attribute direction of
    feature f and s_f = +1 when the range's middle lies above the parents' median (else −1);
    strength = 0 is plain rejection sampling from the prior.

    Returns
    -------
    desc : ndarray of shape (accepted, n, 4)
    report : dict with "candidates", "accepted", "acceptance_rate", "directions_norm"
    """
    ranges = _feature_ranges(ranges)
    names = list(ranges)
    shift = np.zeros(parent_mu.shape[1], np.float32)
    if strength:
        _, pf = _feature_table(parent_desc, names, resolution=resolution, coarse=coarse, max_pieces=None)
        for j, name in enumerate(names):
            d = attribute_direction(parent_mu, pf[:, j], quantile)
            lo, hi = ranges[name]
            sign = 1.0 if 0.5 * (lo + hi) >= np.nanmedian(pf[:, j]) else -1.0
            shift += sign * d
    kept, tried = [], 0
    while sum(len(x) for x in kept) < count and tried < max_candidates:
        key, sub = jax.random.split(key)
        n_try = min(batch, max_candidates - tried)
        z = sample_latents(sub, n_try, parent_mu.shape[1]) + strength * shift
        desc = decode_latents(model, standardizer, z, *sample_factors(standardizer, sub, n_try))
        valid, table = _feature_table(desc, names, resolution=resolution, coarse=coarse, max_pieces=max_pieces)
        ok = valid.copy()
        for j, name in enumerate(names):
            lo, hi = ranges[name]
            with np.errstate(invalid="ignore"):
                ok &= (table[:, j] >= lo) & (table[:, j] <= hi)
        kept.append(desc[ok])
        tried += n_try
    out = np.concatenate(kept)[:count] if kept else np.zeros((0, *parent_desc.shape[1:]), np.float32)
    accepted_total = int(sum(len(x) for x in kept))
    return out, {
        "candidates": tried,
        "accepted": len(out),
        "acceptance_rate": accepted_total / max(tried, 1),
        "direction_norm": float(np.linalg.norm(shift)),
    }


# ---------------------------------------------------------------------------------------------
# the stage


def _write_set(folder: Path, desc, names, *, units, source, meta, mesh_resolution, label, labels, valid) -> dict:
    """Avatars (npz), one STL per valid avatar, and a picture strip in `folder`."""
    from mbgen import plots

    folder.mkdir(parents=True, exist_ok=True)
    AvatarSet(k=desc[..., 0], centers=desc[..., 1:], names=names, units=units, source=source,
              metrics={"valid": valid.astype(np.float32)}, meta=meta).save(folder / "avatars.npz")
    meshes = []
    for i, name in enumerate(names):
        mesh = None
        if valid[i]:
            try:
                mesh = Metaball(k=desc[i, :, 0], centers=desc[i, :, 1:]).mesh(mesh_resolution)
            except ValueError as exc:  # thinner than this mesh resolution: draw as rejected
                log.warning("%s: %s", name, exc)
        if mesh is not None:
            atomic_write(folder / f"{name}.stl", lambda t, m=mesh: m.export(t, file_type="stl"))
        meshes.append(mesh)
    plots.mesh_strip(meshes, labels, folder / "strip.png", title=label)
    return {"count": len(names), "valid": int(valid.sum())}


def run_generate(cfg, ctx) -> dict[str, float]:
    """The `generate` stage: train/model/ → generate/clones.npz (+ arithmetic/, targeted/)."""
    from mbgen.vae.train import VAEConfig, load_model

    g = cfg.generate
    model_dir = ctx.artefact("train", "model")
    model, st, mconf = load_model(model_dir, expect=VAEConfig.from_cfg(cfg.model))
    units = str(mconf.get("units", "m"))
    out = ctx.stage_dir
    key = jax.random.key(int(g.seed))
    k_sample, k_noise, k_target = jax.random.split(key, 3)
    vcheck = dict(resolution=int(g.validate.resolution), coarse=int(g.validate.coarse),
                  max_pieces=None if g.validate.max_pieces is None else int(g.validate.max_pieces))

    count = int(g.count)
    if count < 1:
        raise ValueError(f"generate.count must be >= 1, got {count}")
    t0 = time.time()
    z = sample_latents(k_sample, count, model.cfg.latent)
    # a size-factored model draws each clone's size from the parents' fitted log-normal, a
    # conditional one its aspects from their fitted normal; the keys are folded from the sampling
    # key, so z is the same draw as an unconditional joint model's
    reach, cond = sample_factors(st, k_sample, count)
    desc = decode_latents(model, st, z, reach, cond)
    t_decode = time.time() - t0
    valid, reasons, _ = check_solids(desc, **vcheck)
    t_check = time.time() - t0 - t_decode

    latents_path = Path(model_dir) / "latents.npz"
    with np.load(latents_path, allow_pickle=False) as zf:
        parent_mu, parent_names = zf["mu"], [str(x) for x in zf["names"]]
        has_reach = "reach" in zf.files
        parent_log_reach = np.log(zf["reach"]) if has_reach else np.zeros(len(parent_mu))
        parent_cond = zf["cond"] if "cond" in zf.files else np.zeros((len(parent_mu), 0), np.float32)
        saved_parents = zf["desc"] if "desc" in zf.files else None
    if st.size == "factored" and not has_reach:
        raise ValueError(f"{latents_path}: a size-factored model needs the parents' reaches ('reach'); retrain the model")
    if parent_cond.shape != (len(parent_mu), st.condition_dim):
        raise ValueError(f"{latents_path}: parents' conditions of shape {parent_cond.shape}, the model reads "
                         f"{st.condition_dim} per grain; retrain the model")
    cond_or_none = (lambda c: c if st.condition_dim else None)
    # the parents themselves (models saved before they were stored: the model's reconstructions)
    parent_desc = saved_parents if saved_parents is not None else decode_latents(
        model, st, parent_mu, sized(st, parent_log_reach), cond_or_none(parent_cond))
    reasons["copies"] = 0
    if g.reject_copies and valid.any():
        # a clone as near a parent's shape as a copy (evaluate's novelty threshold) is rejected;
        # the parents' descriptors are saved with the model, so the model alone is enough
        copy = reject_copies(desc[valid], parent_desc, float(g.copy_factor))
        reasons["copies"] = int(copy.sum())
        valid[np.flatnonzero(valid)[copy]] = False
    clones = desc[valid]
    if len(clones) == 0:
        raise ValueError(f"generate: all {count} sampled avatars were invalid ({reasons}); the model in {model_dir} is not usable")
    names = [f"clone_{i:05d}" for i in range(len(clones))]
    meta = {"model": str(model_dir), "seed": int(g.seed), "sampled": count, "rejected": reasons}
    # per clone: the reach its shape was drawn at (size-factored models; 1 for joint ones)
    drawn = {"reach": (np.ones(count) if reach is None else reach)[valid].astype(np.float32)}
    AvatarSet(k=clones[..., 0], centers=clones[..., 1:], names=names, units=units,
              source=f"mbgen generate from {model_dir}", metrics=drawn, meta=meta).save(out / "clones.npz")
    metrics = {
        "sampled": float(count),
        "clones": float(len(clones)),
        "rejected": float(count - len(clones)),
        "rejected_empty": float(reasons["empty"]),
        "rejected_pieces": float(reasons["pieces"]),
        "rejected_copies": float(reasons["copies"]),
        "decode_seconds": t_decode,
        "check_seconds": t_check,
    }
    log.info("generate: %d of %d sampled avatars rejected (%s)", count - len(clones), count, reasons)

    a = g.arithmetic
    if a.enabled:
        L = parent_mu.shape[1]

        def pick(i, what):
            """Parent i's latent with its log reach and conditions appended: the arithmetic acts on all alike."""
            if not -len(parent_mu) <= int(i) < len(parent_mu):
                raise ValueError(f"generate.arithmetic.{what}: parent index {i} out of range for {len(parent_mu)} parents in {latents_path}")
            return np.concatenate([parent_mu[int(i)], [parent_log_reach[int(i)]], parent_cond[int(i)]])

        # noise perturbs z only: the parent keeps its size and aspects
        p_noise = pick(a.noise_parent, "noise_parent")
        noise = noise_latents(p_noise[:L], list(a.noise_sigmas), k_noise)
        noise = np.concatenate([noise, np.tile(p_noise[L:], (len(noise), 1))], axis=1)
        ops = {
            "noise": (noise, [f"σ={s:g}" for s in a.noise_sigmas], f"noise around {parent_names[int(a.noise_parent)]}"),
            "interpolation": (interpolate_latents(pick(a.pair[0], "pair"), pick(a.pair[1], "pair"), list(a.alphas)),
                              [f"α={x:g}" for x in a.alphas],
                              f"{parent_names[int(a.pair[0])]} → {parent_names[int(a.pair[1])]}"),
            "addition": (add_latents(pick(a.triple[0], "triple"), pick(a.triple[1], "triple"), pick(a.triple[2], "triple"),
                                     list(a.weights)),
                         [f"w={x:g}" for x in a.weights],
                         f"z3 + w(z1 − z2): {', '.join(parent_names[int(i)] for i in a.triple)}"),
        }
        for op, (zs, labels, title) in ops.items():
            d = decode_latents(model, st, zs[:, :L], sized(st, zs[:, L]), cond_or_none(zs[:, L + 1:]))
            ok, _, _ = check_solids(d, **vcheck)
            res = _write_set(out / "arithmetic" / op, d, [f"{op}_{i:02d}" for i in range(len(d))], units=units,
                             source=f"mbgen generate {op}", meta={"labels": labels, "title": title},
                             mesh_resolution=int(g.mesh_resolution), label=title, labels=labels, valid=ok)
            metrics[f"{op}_valid"] = float(res["valid"])
            ctx.log_artifact(out / "arithmetic" / op / "strip.png", f"generate/arithmetic/{op}")

    t = g.targeted
    if t.enabled and len(t.ranges):
        tcount = int(t.count)
        td, report = targeted_generation(
            model, st, k_target, dict(t.ranges), parent_mu=parent_mu, parent_desc=parent_desc, count=tcount,
            max_candidates=int(t.max_candidates), batch=int(t.batch), strength=float(t.strength),
            quantile=float(t.quantile), **vcheck,
        )
        folder = out / "targeted"
        folder.mkdir(parents=True, exist_ok=True)
        if len(td):
            tnames = [f"targeted_{i:05d}" for i in range(len(td))]
            AvatarSet(k=td[..., 0], centers=td[..., 1:], names=tnames, units=units, source="mbgen generate targeted",
                      meta={"ranges": {k_: list(v) for k_, v in t.ranges.items()}, **report}).save(folder / "avatars.npz")
            show = min(len(td), int(t.strip))
            _write_set(folder / "strip", td[:show], tnames[:show], units=units, source="mbgen generate targeted",
                       meta={}, mesh_resolution=int(g.mesh_resolution), label="targeted: " + ", ".join(
                           f"{k_} in {list(v)}" for k_, v in t.ranges.items()), labels=tnames[:show],
                       valid=np.ones(show, bool))
        metrics.update({f"targeted_{k_}": float(v) for k_, v in report.items()})
        log.info("targeted generation: %d accepted of %d candidates (rate %.3f)", report["accepted"],
                 report["candidates"], report["acceptance_rate"])
    ctx.log_metrics(metrics)
    ctx.log_artifact(out / "clones.npz")
    return metrics
