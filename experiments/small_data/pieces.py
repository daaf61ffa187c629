"""Why clones come out in pieces (issue #19 item 2): which control points detach, and from where in z.

For each run folder (a trained model with its parents in train/model/latents.npz), the sets

* ``parents`` — the parents' own descriptors (as saved with the model);
* ``recon mu`` — each parent's posterior mean μ_i decoded at its own reach and aspects;
* ``recon q`` — z ~ q(z | x_i), `--per-parent` draws a parent, at its own factors;
* ``standard`` — z ~ N(0, I), factors independent: generation's default draw;
* ``standard tT`` — z ~ N(0, T² I) (`--temperatures`), factors independent;
* ``aggregate sS`` — z ~ the aggregate posterior with each posterior S× its width
  (`--scales`, generate.prior_scale), factors independent

go through generation's validity check (screen 24, settled at 64, one piece) and copy filter
(copy_factor 0.25). For each clone in pieces, the fine grid (64) is labelled (26-connected) and
each active control point is assigned to the piece its cell touches (a control point none of
whose cell corners is inside forms its own sub-grid piece, as in `mbgen.generate._count_pieces`);
the points outside the largest piece are the *detached* ones. Per set: the rates, and for the
detached points their weight share k / Σk, their weight against the median weight of the same
avatar, their distance to the nearest control point of the main piece (in units of the reach
√Σk), their slot (the matched template's index), and the volume share of the detached pieces;
for comparison the same quantities over all points of the valid clones. Also, per set, the
piece rate by quartile of ‖z‖ (standard) and of the drawn aspects' distance from their mean.

Usage:

    python experiments/small_data/pieces.py RUN_DIR [...] [--count 300] [--seed 0] [--per-parent 10]
        [--temperatures 0.8] [--scales 0.5 1] [--out F.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np
from scipy import ndimage

from mbgen.generate import (_CELL_CORNERS, check_solids, decode_latents, draw_clone_factors, reject_copies,
                            sized, solid_grids)
from mbgen.latent_prior import sample_prior
from mbgen.vae.train import load_model

SCREEN = dict(resolution=24, coarse=16, fine=64, max_pieces=1)


def piece_anatomy(desc, *, fine: int = 64, coarse: int = 16) -> list[dict]:
    """Per avatar (N, n, 4): the pieces of its solid on the `fine` grid and which control points lie in which.

    Returns one dict per avatar: "pieces" (count, sub-grid ones included), "detached" (indices of
    the active control points outside the largest piece), "main" (those in it) and
    "detached_volume" (the share of inside nodes outside the largest piece).
    """
    desc = np.asarray(desc, np.float32)
    values, origin, spacing = solid_grids(desc, resolution=fine, coarse=coarse)
    full = np.ones((3, 3, 3), bool)
    out = []
    for i in range(len(desc)):
        inside = values[i] <= 1.0
        labels, count = ndimage.label(inside, structure=full)
        k, c = desc[i, :, 0], desc[i, :, 1:]
        act = np.flatnonzero(k > 0)
        cell = np.floor((c[act] - origin[i]) / spacing[i]).astype(np.int64)
        corners = cell[:, None, :] + _CELL_CORNERS[None]
        shape = np.asarray(labels.shape)
        on = np.all((corners >= 0) & (corners < shape), axis=-1)
        at = np.clip(corners, 0, shape - 1)
        seen = np.where(on, labels[at[..., 0], at[..., 1], at[..., 2]], 0)
        lab = seen.max(axis=1)  # 0: a sub-grid piece of its own
        sizes = np.bincount(labels.ravel(), minlength=count + 1)
        sizes[0] = 0
        main = int(sizes.argmax()) if count else 0
        out.append({"pieces": int(count) + int((lab == 0).any()),
                    "main": act[lab == main], "detached": act[lab != main],
                    "detached_volume": float(1 - sizes[main] / max(sizes.sum(), 1))})
    return out


def point_stats(desc, pts_of, main_of) -> dict[str, np.ndarray]:
    """Weight share, weight / median weight, distance to the nearest main-piece point (in reaches) and slot
    of the points pts_of[i] of each avatar i (main_of[i]: its main piece's points)."""
    share, rel, dist, slot = [], [], [], []
    for d, pts, main in zip(desc, pts_of, main_of):
        k, c = d[:, 0], d[:, 1:]
        act = k > 0
        r = np.sqrt(k[act].sum())
        med = np.median(k[act])
        for p in pts:
            others = main[main != p]
            share.append(k[p] / k[act].sum())
            rel.append(k[p] / med)
            dist.append(np.linalg.norm(c[others] - c[p], axis=1).min() / r if len(others) else np.nan)
            slot.append(p)
    return {"share": np.asarray(share), "rel_k": np.asarray(rel), "dist": np.asarray(dist), "slot": np.asarray(slot, int)}


def _q(x) -> list[float]:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return [float(v) for v in np.quantile(x, [0.1, 0.5, 0.9])] if len(x) else []


def analyse(name, desc, parents, *, copy_factor: float, z=None, cond=None, dead_slots=None) -> dict:
    """Rates and the anatomy of the detached pieces of one set of decoded avatars."""
    ok, why, _ = check_solids(desc, **SCREEN)
    copy = reject_copies(desc[ok], parents, copy_factor) if ok.any() else np.zeros(0, bool)
    n = len(desc)
    res = {"set": name, "drawn": n, "pieces": int(why["pieces"]), "empty": int(why["empty"]), "copies": int(copy.sum()),
           "pieces_pct": 100 * why["pieces"] / n, "copies_pct": 100 * copy.sum() / n,
           "rejected_pct": 100 * (n - ok.sum() + copy.sum()) / n}
    bad = np.flatnonzero(~ok & (desc[..., 0] > 0).any(axis=1))
    if len(bad):
        anat = piece_anatomy(desc[bad])
        det = point_stats(desc[bad], [a["detached"] for a in anat], [a["main"] for a in anat])
        ndet = np.array([len(a["detached"]) for a in anat])
        vol = np.array([a["detached_volume"] for a in anat])
        slots = np.bincount(det["slot"], minlength=desc.shape[1])
        res["detached"] = {"points_per_clone": _q(ndet), "volume_share_pct": _q(100 * vol),
                           "k_share_pct": _q(100 * det["share"]), "k_over_median": _q(det["rel_k"]),
                           "dist_reach": _q(det["dist"]),
                           "top_slots": [[int(s), int(slots[s])] for s in np.argsort(-slots)[:5]],
                           "n_points": int(len(det["slot"]))}
        if dead_slots is not None:
            # the parents' inactive slots (k <= 0 in at least one parent, matched): the share of the
            # detached points in them, against the share of such slots among all
            res["detached"]["in_parents_dead_slots_pct"] = float(100 * np.isin(det["slot"], dead_slots).mean())
            res["detached"]["dead_slots_of_all_pct"] = float(100 * len(dead_slots) / desc.shape[1])
    good = np.flatnonzero(ok)[:100]
    if len(good):
        acts = [np.flatnonzero(desc[i, :, 0] > 0) for i in good]
        ref = point_stats(desc[good], acts, acts)
        res["all_points_valid"] = {"k_share_pct": _q(100 * ref["share"]), "k_over_median": _q(ref["rel_k"]),
                                   "dist_reach": _q(ref["dist"])}
    piece = ~ok & (desc[..., 0] > 0).any(axis=1)
    for label, v in (("z_norm", None if z is None else np.linalg.norm(z, axis=1)),
                     ("cond_norm", None if cond is None else np.linalg.norm(cond, axis=1))):
        if v is None:
            continue
        edges = np.quantile(v, [0.25, 0.5, 0.75])
        qi = np.searchsorted(edges, v)
        res[f"pieces_pct_by_{label}_quartile"] = [float(100 * piece[qi == j].mean()) for j in range(4)]
    return res


def run(run_dir: Path, *, count: int, seed: int, per_parent: int, temperatures, scales, copy_factor: float = 0.25):
    model_dir = Path(run_dir) / "train" / "model"
    model, st, config = load_model(model_dir)
    with np.load(model_dir / "latents.npz") as zf:
        mu, logvar, parents = zf["mu"], zf["logvar"], zf["desc"]
        log_reach = np.log(zf["reach"]) if "reach" in zf.files else np.zeros(len(mu))
        cond = zf["cond"] if "cond" in zf.files else None
    cnd = (lambda c: c if st.condition_dim else None)
    from mbgen.vae.data import orient_descriptors

    matched, _ = st.prepare(orient_descriptors(parents))
    dead = np.flatnonzero((matched[..., 0] <= 0).any(axis=0))
    slot_out = {"parents_dead_points": int((matched[..., 0] <= 0).sum()), "dead_slots": dead.tolist(),
                "decoded_k_at_dead_points": None}
    mu_desc = decode_latents(model, st, mu, None, cnd(cond))  # unit reach, the decoder's slots
    if (matched[..., 0] <= 0).any():
        slot_out["decoded_k_at_dead_points"] = _q(mu_desc[..., 0][matched[..., 0] <= 0])
        slot_out["decoded_k_at_live_points"] = _q(mu_desc[..., 0][matched[..., 0] > 0])
        zeroed = mu_desc.copy()
        zeroed[..., 0][matched[..., 0] <= 0] = 0.0
        slot_out["recon_mu_pieces_with_dead_points_zeroed"] = int(check_solids(zeroed, **SCREEN)[1]["pieces"])
    kw = dict(copy_factor=copy_factor, dead_slots=dead)
    out = [analyse("parents", parents, parents, copy_factor=copy_factor)]
    out.append(analyse("recon mu", decode_latents(model, st, mu, sized(st, log_reach), cnd(cond)), parents, **kw))
    key = jax.random.key(seed)
    rep = np.repeat(np.arange(len(mu)), per_parent)
    zq = mu[rep] + np.exp(0.5 * logvar[rep]) * np.asarray(jax.random.normal(jax.random.fold_in(key, 9), (len(rep), mu.shape[1])))
    out.append(analyse("recon q", decode_latents(model, st, zq, sized(st, log_reach[rep]), cnd(None if cond is None else cond[rep])),
                       parents, **kw))
    z0 = sample_prior(key, count, mu.shape[1], kind="standard")
    for t in [1.0, *temperatures]:
        z = z0 * float(t)
        r, c = draw_clone_factors(st, jax.random.fold_in(key, 1), z, kind="independent")
        name = "standard" if t == 1.0 else f"standard t{t:g}"
        out.append(analyse(name, decode_latents(model, st, z, r, c), parents, z=z, cond=c, **kw))
    for s in scales:
        z = sample_prior(jax.random.fold_in(key, 5), count, mu.shape[1], kind="aggregate", mu=mu, logvar=logvar, scale=s)
        r, c = draw_clone_factors(st, jax.random.fold_in(key, 1), z, kind="independent")
        out.append(analyse(f"aggregate s{s:g}", decode_latents(model, st, z, r, c), parents, z=z, cond=c, **kw))
    steps = config.get("novelty_stopped") or config.get("steps_done")
    return {"run": str(run_dir), "kept_step": steps, "inactive": st.inactive, "slots": slot_out, "sets": out}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dirs", type=Path, nargs="+")
    ap.add_argument("--count", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--per-parent", type=int, default=10)
    ap.add_argument("--temperatures", type=float, nargs="*", default=[])
    ap.add_argument("--scales", type=float, nargs="*", default=[])
    ap.add_argument("--copy-factor", type=float, default=0.25)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    results = []
    for run_dir in args.run_dirs:
        res = run(run_dir, count=args.count, seed=args.seed, per_parent=args.per_parent,
                  temperatures=args.temperatures, scales=args.scales, copy_factor=args.copy_factor)
        print(json.dumps({k: v for k, v in res.items() if k != "sets"}), flush=True)
        for s in res["sets"]:
            print(json.dumps(s), flush=True)
        results.append(res)
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
