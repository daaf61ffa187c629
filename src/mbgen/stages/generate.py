"""Stage `generate`: train/model/ -> generate/clones.npz, plus latent arithmetic (arithmetic/<op>/)
and targeted generation (targeted/) (paper §2.3, §3.4; SPEC §4).

`shard`/`num_shards` split the drawing and validity checking of many clones across jobs, as
serialize's and evaluate's shards do: shard i draws from its own key stream until
ceil(count / N) clones are kept and writes them to generate/parts/ (with a fingerprint of the
model and the generate settings), and stops there (no manifest); a plain run then finds every
shard's part, joins them in shard order (the first `count`), and goes on with the arithmetic and
targeted generation. The shards' clones are other draws than an unsharded run's, from the same
distribution.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import time
from pathlib import Path

import jax
import numpy as np

from mbgen import plots
from mbgen.config import AppConfig, small_set_for_stage
from mbgen.generate import (add_latents, check_solids, decode_latents, interpolate_latents, noise_latents,
                            reject_copies, round_key, draw_clone_inputs, sample_latents, select_matched, sized,
                            targeted_generation, Delivery, draw_until, validity_options, widen_factors)
from mbgen.io.files import atomic_write
from mbgen.metaball import AvatarSet, Metaball
from mbgen.vae.train import load_model

log = logging.getLogger(__name__)


def _write_set(folder: Path, desc, names, *, units, source, meta, mesh_resolution, label, labels, valid) -> dict:
    """Avatars (npz), one STL per valid avatar, and a picture strip in `folder`."""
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


def _shard_fingerprint(model_dir: Path, g) -> str:
    """What a shard's clones depend on: every file of the model, the generate settings that change the
    draw (not the shard split, the arithmetic, targeted generation, meshing or the processes) and the
    installed mbgen's code (`mbgen.pipeline.code_version`: a shard drawn or chosen by other code is
    drawn again)."""
    from mbgen.pipeline import code_version, file_sha256

    settings = {k: v for k, v in dataclasses.asdict(g).items()
                if k not in ("shard", "num_shards", "arithmetic", "targeted", "mesh_resolution", "workers")
                and not (k in ("select_pool", "select_jitter", "select_spread") and g.select == "none")}
    files = {p.relative_to(model_dir).as_posix(): file_sha256(p) for p in sorted(Path(model_dir).rglob("*")) if p.is_file()}
    key = {"settings": settings, "model": files, "mbgen_version": code_version()}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()


def _shard_part(parts: Path, shard: int, num_shards: int) -> Path:
    return parts / f"clones_shard{shard:03d}of{num_shards:03d}.npz"


def _merged_shards(parts: Path, fingerprint: str, count: int) -> tuple[int, Delivery] | None:
    """The shards' clones joined in shard order (the first `count`), with the number of kept clones
    they were chosen from (generate.select), when every shard of one split finished with this model
    and these settings; None when no such complete split is there."""
    if not parts.is_dir():
        return None
    splits, other = {}, 0
    for path in sorted(parts.glob("clones_shard*of*.npz")):
        try:
            part = AvatarSet.load(path)
        except (OSError, ValueError) as exc:
            log.warning("%s: unreadable shard part (%s); ignored", path, exc)
            continue
        if part.meta.get("fingerprint") != fingerprint:
            other += 1
            continue
        splits.setdefault(int(part.meta["num_shards"]), {})[int(part.meta["shard"])] = part
    if other:
        log.warning("generate: %d shard parts in %s were drawn with another model, other settings or other mbgen "
                    "code; ignored", other, parts)
    for n, got in sorted(splits.items()):
        if len(got) < n:
            log.warning("generate: %d of %d shards of a split are in %s; missing shards %s; drawing here instead",
                        len(got), n, parts, sorted(set(range(n)) - set(got)))
            continue
        sets = [got[i] for i in range(n)]
        desc = np.concatenate([np.concatenate([a.k[..., None], a.centers], axis=-1) for a in sets])
        reach = np.concatenate([a.metrics["reach"] for a in sets])
        if len(desc) < count:
            log.warning("generate: the %d shards in %s hold %d clones, fewer than generate.count=%d; drawing here",
                        n, parts, len(desc), count)
            continue
        reasons = {}
        for a in sets:
            for key_, val in a.meta.get("rejected", {}).items():
                reasons[key_] = reasons.get(key_, 0) + int(val)
        log.info("generate: joined %d shards from %s", n, parts)
        pooled = sum(int(a.meta.get("pooled", len(a.k))) for a in sets)
        return pooled, Delivery(kept=(desc[:count].astype(np.float32), reach[:count].astype(np.float32)),
                        drawn=sum(int(a.meta["sampled"]) for a in sets),
                        accepted=sum(int(a.meta["accepted"]) for a in sets),
                        rounds=sum(int(a.meta["rounds"]) for a in sets), reasons=reasons)
    return None


def _refuse_short(delivery: Delivery, count: int, asked: str, cap: str, model_dir) -> None:
    """The clear error when the cap on draws came before `count` clones were kept."""
    if len(delivery.kept[0]) >= count:
        return
    need = f"about {int(np.ceil(count / delivery.acceptance_rate))} draws at this rate" if delivery.accepted else \
        "no draw was accepted"
    raise ValueError(
        f"generate: {asked} clones asked, but {cap} reached with {delivery.summary()}; {need}: raise "
        f"generate.max_draws, lower generate.count, or retrain the model in {model_dir}")


def run(cfg: AppConfig, ctx) -> dict[str, float]:
    """train/model/ → generate/clones.npz (+ arithmetic/, targeted/)."""
    model_dir = ctx.artefact("train", "model")
    model, st, mconf = load_model(model_dir, expect=cfg.model)
    # a small set's clones are drawn as its model was trained (config.for_parents): one trained as a
    # small set as a small set, unless small_set.max_parents now leaves it out; one trained as composed
    # ({} recorded), or saved before the record (all trained as composed), as composed
    if mconf.get("small_set"):
        cfg, small = small_set_for_stage(cfg, int(mconf["parents"]), ctx, "generate", recorded=mconf["small_set"])
    else:
        small = {}
    g = cfg.generate
    units = str(mconf.get("units", "m"))
    out = ctx.stage_dir
    key = jax.random.key(int(g.seed))
    k_sample, k_noise, k_target = jax.random.split(key, 3)
    vcheck = validity_options(g.validate)

    count = int(g.count)
    if count < 1:
        raise ValueError(f"generate.count must be >= 1, got {count}")
    latents_path = Path(model_dir) / "latents.npz"
    with np.load(latents_path, allow_pickle=False) as zf:
        parent_mu, parent_names = zf["mu"], [str(x) for x in zf["names"]]
        parent_logvar = zf["logvar"] if "logvar" in zf.files else None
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

    seconds = {"decode": 0.0, "check": 0.0, "copies": 0.0, "select": 0.0}
    # the pool's factors are widened only for a choice to bring them back (a pool larger than count)
    spread = float(g.select_spread) if g.select != "none" and float(g.select_pool) > 1 else 1.0

    def draw_with(k_stream, size, round_):
        key = round_key(k_stream, round_)
        t0 = time.time()
        z, reach, cond = draw_clone_inputs(st, key, size, model.cfg.latent, prior=str(g.prior),
                                           prior_scale=float(g.prior_scale), factors=str(g.factors),
                                           jitter=float(g.factor_jitter), ridge=float(g.factor_ridge), mu=parent_mu,
                                           logvar=parent_logvar, log_reach=parent_log_reach, cond=parent_cond)
        if spread != 1.0:  # the pool's proposal; the choice brings it back to the parents' spread
            reach, cond = widen_factors(reach, cond, parent_log_reach, parent_cond, spread)
        desc = decode_latents(model, st, z, reach, cond)
        t1 = time.time()
        valid, why, _ = check_solids(desc, **vcheck)
        t2 = time.time()
        why["copies"] = 0
        if g.reject_copies and valid.any():
            # a clone as near a parent's shape as a copy (evaluate's novelty threshold) is rejected;
            # the parents' descriptors are saved with the model, so the model alone is enough
            copy = reject_copies(desc[valid], parent_desc, float(g.copy_factor))
            why["copies"] = int(copy.sum())
            valid[np.flatnonzero(valid)[copy]] = False
        seconds["decode"] += t1 - t0
        seconds["check"] += t2 - t1
        seconds["copies"] += time.time() - t2
        # per clone: the reach its shape was drawn at (size-factored models; 1 for joint ones)
        drawn_reach = np.ones(size) if reach is None else np.asarray(reach)
        return (desc[valid], drawn_reach[valid].astype(np.float32)), why

    def deliver(k_stream, want: int, max_draws: int, seed) -> tuple[Delivery, int]:
        """`want` clones and the number kept before any selection: the first `want` kept, or with
        generate.select=matched the `want` of a pool of select_pool x want kept clones (fewer when
        max_draws comes first, with a warning) whose mesh aspects, sphericity and volume spread as the
        parents' (`select_matched`)."""
        pool = want if g.select == "none" else max(want, math.ceil(float(g.select_pool) * want))
        delivery = draw_until(lambda size, r: draw_with(k_stream, size, r), pool, max_draws=max_draws,
                              batch=int(g.batch))
        kept = len(delivery.kept[0])
        if spread != 1.0 and kept <= want:
            log.warning("generate: generate.max_draws=%d left no pool to choose from (%d kept for %d); the %d "
                        "delivered are drawn with sizes and aspects %.3g x as wide as the parents' "
                        "(generate.select_spread)", max_draws, kept, want, kept, spread)
        if g.select != "none" and kept < pool:
            log.warning("generate: a pool of %d kept clones, not %d (select_pool=%s): generate.max_draws=%d came "
                        "first at acceptance rate %.3f; the %d delivered are chosen from fewer",
                        kept, pool, g.select_pool, max_draws, delivery.acceptance_rate, want)
        if g.select == "none" or kept <= want:
            return delivery, kept
        t0 = time.time()
        idx = select_matched(delivery.kept[0], parent_desc, want, seed=seed,
                             jitter=None if g.select_jitter is None else float(g.select_jitter),
                             workers=int(g.workers))
        seconds["select"] += time.time() - t0
        log.info("generate: %d chosen of a pool of %d kept (generate.select=%s)", want, kept, g.select)
        return dataclasses.replace(delivery, kept=tuple(a[idx] for a in delivery.kept)), kept

    shard, num_shards = int(g.shard), int(g.num_shards)
    parts = out / "parts"
    fingerprint = _shard_fingerprint(model_dir, g)
    if num_shards > 1:
        # this shard's own stream of rounds: keys folded apart from the unsharded stream's
        k_shard = jax.random.fold_in(jax.random.fold_in(k_sample, 11), shard)
        want = math.ceil(count / num_shards)
        delivery, pooled = deliver(k_shard, want, math.ceil(int(g.max_draws) / num_shards), [int(g.seed), shard])
        _refuse_short(delivery, want, f"shard {shard} of {num_shards}: {want} of generate.count={count}",
                      f"its share of generate.max_draws={int(g.max_draws)} ({math.ceil(int(g.max_draws) / num_shards)})",
                      model_dir)
        parts.mkdir(parents=True, exist_ok=True)
        clones, clone_reach = delivery.kept
        AvatarSet(k=clones[..., 0], centers=clones[..., 1:], names=[f"shard{shard:03d}_{i:05d}" for i in range(want)],
                  units=units, metrics={"reach": clone_reach},
                  meta={"fingerprint": fingerprint, "shard": shard, "num_shards": num_shards,
                        "sampled": delivery.drawn, "accepted": delivery.accepted, "rounds": delivery.rounds,
                        "rejected": delivery.reasons, "pooled": pooled}).save(_shard_part(parts, shard, num_shards))
        log.info("generate shard %d of %d: %s", shard, num_shards, delivery.summary())
        return {"clones": float(want), "sampled": float(delivery.drawn), "accepted": float(delivery.accepted),
                "acceptance_rate": float(delivery.acceptance_rate), "complete": 0.0}
    merged = _merged_shards(parts, fingerprint, count)
    if merged is None:
        delivery, pooled = deliver(k_sample, count, int(g.max_draws), int(g.seed))
    else:
        pooled, delivery = merged
    clones, clone_reach = delivery.kept
    reasons = {key: delivery.reasons.get(key, 0) for key in ("empty", "pieces", "copies")}
    _refuse_short(delivery, count, f"generate.count={count}", f"generate.max_draws={int(g.max_draws)}", model_dir)
    names = [f"clone_{i:05d}" for i in range(len(clones))]
    meta = {"model": str(model_dir), "seed": int(g.seed), "prior": str(g.prior), "prior_scale": float(g.prior_scale),
            "factors": str(g.factors), "factor_jitter": float(g.factor_jitter),
            "sampled": delivery.drawn, "accepted": delivery.accepted,
            "acceptance_rate": delivery.acceptance_rate, "rejected": reasons, "select": str(g.select),
            "select_pool": float(g.select_pool), "select_jitter": g.select_jitter,
            "select_spread": spread, "pooled": pooled, "small_set": small}
    AvatarSet(k=clones[..., 0], centers=clones[..., 1:], names=names, units=units,
              source=f"mbgen generate from {model_dir}", metrics={"reach": clone_reach}, meta=meta).save(out / "clones.npz")
    metrics = {
        "sampled": float(delivery.drawn),
        "clones": float(len(clones)),
        "accepted": float(delivery.accepted),
        "acceptance_rate": float(delivery.acceptance_rate),
        "draw_rounds": float(delivery.rounds),
        "rejected": float(delivery.drawn - delivery.accepted),
        "rejected_empty": float(reasons["empty"]),
        "rejected_pieces": float(reasons["pieces"]),
        "rejected_copies": float(reasons["copies"]),
        "decode_seconds": seconds["decode"],
        "check_seconds": seconds["check"],
        "copy_check_seconds": seconds["copies"],
        # the kept clones the delivered ones were chosen from (with generate.select=none the clones kept,
        # which joined shards may hold a few more of than count)
        "pooled": float(pooled),
        "select_seconds": seconds["select"],
        "small_set": float(bool(small)),
    }
    log.info("generate: %s", delivery.summary())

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
        log.info("targeted generation: %d kept; %d accepted of %d candidates (rate %.3f)", report["kept"],
                 report["accepted"], report["candidates"], report["acceptance_rate"])
        if report["kept"] < tcount:
            log.warning("targeted generation: %d of generate.targeted.count=%d found in generate.targeted.max_candidates"
                        "=%d candidates", report["kept"], tcount, report["candidates"])
    ctx.log_metrics(metrics)
    ctx.log_artifact(out / "clones.npz")
    return metrics
