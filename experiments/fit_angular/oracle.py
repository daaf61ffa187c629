"""Oracle fit of issue #18: how close can the form sum k_i/|x - x_i|^2 = 1 get to the true solid at fixed n
when its inside/outside labels are exact?

    python experiments/fit_angular/oracle.py GRAINS.npz [--seed 0] [--config default] [--variants base,sharp]
        [--n2 80] [--out DIR]

GRAINS is a segment stage's grains.npz (`mbgen data=cobble_20 'stages=[segment]'`). For the grains with
a true solid (their `Grain.mesh`: the outer shell, wound outward, as `mbgen.io.grains.outer_shell` made it
when the data were read; checked again here):

1. (a) the stage's own fit (`mbgen.serialize.fit.fit_grains`, conf/serializer/CONFIG.yaml) and its report;
2. a labelled pool per grain in the fitting frame of that fit: the nodes of several grids with random
   sub-cell origins, labelled inside/outside by `mbgen.serialize.metrics.mesh_occupancy` (exact ray
   parity of the closed mesh, the truth of the fit report's IoU), drawn from a thin band around the
   surface (unsigned distance to a dense sample of the mesh) and uniformly over the padded box;
   the share of box points inside times the box volume is checked against the mesh volume (sign,
   orientation and cavities would show there);
3. (b) Adam on the stage's logistic occupancy loss T * mean softplus(-y log f / T)
   (`mbgen.serialize.occupancy.occupancy_loss_and_grad`: the hand-written gradient `field_pullback`),
   with k projected onto k >= 0 after each step, n fixed, centres and k free, from the stage's avatar;
   a variant per --variants (temperature schedule, band, steps, lr);
4. (c) the same from the --n2-variant's oracle avatar split to each --n2 (every centre into two at
   +-0.01 along a random direction, k halved: nearly the same field), each n from the one before;
5. every avatar measured by the stage's report (`mbgen.serialize.metrics.fit_metrics` with the
   config's metrics block, i.e. the fit_report.csv columns), and A and phi again with the avatar
   meshed at 96 instead of 48 cells (the report's own meshing error).

Writes DIR/stage_<config>_s<seed>.csv and DIR/oracle_<variant>_n<n>_s<seed>.csv (quick.py's columns plus
err_A_r96, err_phi_r96; oracle_table.py and seeds.py read them), the avatars (fitting frame) as .npz, and
prints the loss curves.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import trimesh
from scipy.ndimage import distance_transform_edt

from mbgen.features import shape_features
from mbgen.io.grains import GrainSet, outer_shell
from mbgen.metaball import Metaball
from mbgen.serialize.fit import fit_grains, hull_from_config, serializer_config
from mbgen.serialize.init import outward_normals
from mbgen.serialize.kernel import field_at_jit
from mbgen.serialize.metrics import fit_metrics, mesh_occupancy
from mbgen.serialize.occupancy import occupancy_loss_and_grad

KEYS = ("iou", "err_A", "err_V", "err_phi", "err_C", "area_err", "vol_err", "cloud_dist_p95", "normal_cos", "active",
        "seconds", "err_A_r96", "err_phi_r96")

# variant: temperature from T0 to T1 (geometric), steps, peak lr, near-band half-width (fitting frame,
# unit RMS radius), share of the pool in a tight band of half-width `tight`, share uniform over the box
VARIANTS = {
    # the stage's polish constants (T 0.1, band 0.15, 20 % box points), exact labels, 10x the steps
    "base": dict(T0=0.1, T1=0.1, steps=3000, lr=1e-3, band=0.15, tight=0.03, tight_share=0.0, far=0.2, batch=4000),
    # aimed at the surface: temperature annealed 0.1 -> 0.01, half the pool within 0.03 of the surface
    "sharp": dict(T0=0.1, T1=0.01, steps=6000, lr=1e-3, band=0.15, tight=0.03, tight_share=0.5, far=0.15, batch=4000),
    # sharper still and longer, lower final lr
    "sharp2": dict(T0=0.05, T1=0.003, steps=12000, lr=5e-4, band=0.1, tight=0.015, tight_share=0.6, far=0.1, batch=4000),
    # sharp's pool and temperatures, 3x the peak lr and twice the steps: does a bigger step leave the plateau?
    "hot": dict(T0=0.1, T1=0.01, steps=12000, lr=3e-3, band=0.15, tight=0.03, tight_share=0.5, far=0.15, batch=4000),
}


def frame_mesh(mesh: trimesh.Trimesh, hull) -> trimesh.Trimesh:
    return trimesh.Trimesh(hull.to_frame(mesh.vertices), np.asarray(mesh.faces), process=False)


def exact_candidates(mf: trimesh.Trimesh, *, band: float, rng: np.random.Generator, grids: int = 4, res: int = 256,
                     box: int = 200000):
    """Nodes (fitting frame) of `grids` grids with random origins over the mesh's box padded by 8 %, labelled
    exactly (+1 inside) by `mesh_occupancy`: those within `band` of the surface with their distance to it
    (Euclidean distance transform of the occupancy, to within half a node spacing), and `box` of all nodes;
    and the volume check, inside share x box volume / mesh volume."""
    lo, hi = mf.bounds
    pad = 0.08 * (hi - lo)
    blo, bhi = lo - pad, hi + pad
    h = float((bhi - blo).max()) / (res - 1)
    shape = tuple(int(np.ceil((bhi[i] - blo[i]) / h)) + 1 for i in range(3))
    near, boxes, vol_in = [], [], 0
    for _ in range(grids):
        origin = blo - h * rng.uniform(0.0, 1.0, 3)
        occ = mesh_occupancy(mf, origin, h, shape)
        vol_in += int(occ.sum())
        d = np.where(occ, distance_transform_edt(occ), distance_transform_edt(~occ)).ravel()
        d = (d - 0.5) * h
        nb = np.flatnonzero(d < band)
        pick = rng.choice(occ.size, size=box // grids, replace=False)
        for idx, dst in ((nb, near), (pick, boxes)):
            X = origin + h * np.stack(np.unravel_index(idx, shape), axis=1)
            dst.append((X.astype(np.float32), np.where(occ.ravel()[idx], 1.0, -1.0).astype(np.float32),
                        d[idx].astype(np.float32)))
    cat = lambda parts, j: np.concatenate([p[j] for p in parts])  # noqa: E731
    return dict(Xn=cat(near, 0), Yn=cat(near, 1), Dn=cat(near, 2), Xb=cat(boxes, 0), Yb=cat(boxes, 1),
                vol_check=vol_in * h**3 / grids / mf.volume, spacing=h)


def draw_pool(cand, *, samples: int, band: float, tight: float, tight_share: float, far: float, rng):
    """A pool of `samples` exact-labelled points: uniform within `band` of the surface, a share within
    `tight`, a share uniform over the box (last, for the box IoU); q (S, 3), y (S,), and the box count."""
    n_far, n_tight = int(round(far * samples)), int(round(tight_share * samples))
    inb, it = np.flatnonzero(cand["Dn"] < band), np.flatnonzero(cand["Dn"] < tight)
    j = np.concatenate([rng.choice(inb, samples - n_far - n_tight, replace=False),
                        rng.choice(it, n_tight, replace=len(it) < n_tight)])
    fb = rng.choice(len(cand["Xb"]), n_far, replace=False)
    q = np.concatenate([cand["Xn"][j], cand["Xb"][fb]])
    y = np.concatenate([cand["Yn"][j], cand["Yb"][fb]])
    return q, y, n_far


@partial(jax.jit, static_argnames=("steps", "batch", "total", "lr", "T0", "T1"))
def _chunk(params, ost, Q, Y, keys, t0, *, steps, batch, total, lr, T0, T1):
    """`steps` Adam steps (of `total`) from step t0 on G grains: k (G, n), c (G, n, 3), Q (G, S, 3), Y (G, S)."""
    opt = optax.adam(optax.warmup_cosine_decay_schedule(0.0, lr, min(200, total // 10), total, lr * 0.01))

    def step(state, xs):
        (k, c), ost = state
        t, kk = xs
        T = T0 * (T1 / T0) ** (t / total)
        idx = jax.vmap(lambda key: jax.random.randint(key, (batch,), 0, Q.shape[1]))(jax.random.split(kk, Q.shape[0]))
        q = jnp.take_along_axis(Q, idx[..., None], axis=1)
        yy = jnp.take_along_axis(Y, idx, axis=1)
        per, g = occupancy_loss_and_grad(k, c, q, yy, T)
        g = jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
        upd, ost = opt.update(g, ost, (k, c))
        k, c = optax.apply_updates((k, c), upd)
        return ((jnp.maximum(k, 0.0), c), ost), per

    ts = t0 + jnp.arange(steps, dtype=jnp.float32)
    (params, ost), hist = jax.lax.scan(step, (params, ost), (ts, jax.random.split(keys, steps)))
    return params, ost, hist


def oracle_polish(k, c, Q, Y, n_far, v, seed, log_every=500):
    """Adam on the exact-label occupancy loss; returns k, c and the curve [(step, loss at T1 on the whole
    pool (mean over grains), misclassified share of the pool, box IoU on the uniform points)]."""
    steps = int(v["steps"])
    opt = optax.adam(optax.warmup_cosine_decay_schedule(0.0, v["lr"], min(200, steps // 10), steps, v["lr"] * 0.01))
    params = (jnp.asarray(k, jnp.float32), jnp.asarray(c, jnp.float32))
    ost = opt.init(params)
    Q, Y = jnp.asarray(Q), jnp.asarray(Y)
    key = jax.random.PRNGKey(seed + 1000)
    curve = [(0, *_pool_stats(*params, Q, Y, n_far, v["T1"]))]
    t = 0
    while t < steps:
        s = min(log_every, steps - t)
        key, sk = jax.random.split(key)
        params, ost, _ = _chunk(params, ost, Q, Y, sk, float(t), steps=s, batch=int(v["batch"]), total=steps, lr=float(v["lr"]),
                                T0=float(v["T0"]), T1=float(v["T1"]))
        t += s
        curve.append((t, *_pool_stats(*params, Q, Y, n_far, v["T1"])))
    return np.asarray(params[0], np.float64), np.asarray(params[1], np.float64), curve


def _pool_stats(k, c, Q, Y, n_far, T):
    f = np.concatenate([np.asarray(field_at_jit(k, c, Q[:, i:i + 20000])) for i in range(0, Q.shape[1], 20000)], axis=1)
    Yn = np.asarray(Y)
    z = -Yn * np.log(np.maximum(f, 1e-30)) / T
    loss = float(np.mean(T * np.logaddexp(0.0, z)))
    wrong = float(np.mean((f >= 1.0) != (Yn > 0)))
    a, b = f[:, -n_far:] >= 1.0, Yn[:, -n_far:] > 0
    iou = float(np.mean(np.sum(a & b, 1) / np.maximum(np.sum(a | b, 1), 1)))
    return loss, wrong, iou


def error_kinds(k, c, Q, Y, n_far):
    """Of the pool's band points (not the box ones), the share the avatar misses (inside the true solid,
    f < 1: rounded edges and corners) and the share it adds (outside the solid, f >= 1: bridged
    concavities, bulges), mean over grains."""
    f = np.concatenate([np.asarray(field_at_jit(jnp.asarray(k, jnp.float32), jnp.asarray(c, jnp.float32),
                                                Q[:, i:i + 20000])) for i in range(0, Q.shape[1] - n_far, 20000)], axis=1)
    y = np.asarray(Y)[:, :f.shape[1]]
    return float(np.mean((y > 0) & (f < 1.0))), float(np.mean((y < 0) & (f >= 1.0)))


def split(k, c, n2, rng):
    """n -> n2 control points: the largest-k centres split into two at +-0.01 along a random direction."""
    k, c = np.array(k), np.array(c)
    while len(k) < n2:
        extra = min(len(k), n2 - len(k))
        j = np.argsort(-k)[:extra]
        u = rng.normal(size=(extra, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        k[j] *= 0.5
        k, c = np.concatenate([k, k[j]]), np.concatenate([c, c[j] - 0.01 * u])
        c[j] += 0.01 * u
    return k, c


def measure(g, hull, k, c, cfg):
    mb = Metaball(k=np.asarray(k) * hull.scale**2, centers=hull.from_frame(np.asarray(c)))
    m = fit_metrics(mb, hull.from_frame(hull.points), normals=outward_normals(hull), mesh=g.mesh,
                    resolution=int(cfg.metrics.resolution), iou_grid=int(cfg.metrics.iou_grid), features=True)
    try:
        fa, ft = shape_features(mb.mesh(96)), shape_features(g.mesh)
        m.update(err_A_r96=fa["A"] / ft["A"] - 1.0, err_phi_r96=fa["phi"] / ft["phi"] - 1.0)
    except ValueError:
        m.update(err_A_r96=np.nan, err_phi_r96=np.nan)
    return m


def summary(tag, rows):
    def med(key, a=False):
        x = np.array([r[key] for r in rows], float)
        return np.nanmedian(np.abs(x) if a else x)

    phi = np.array([r["err_phi"] for r in rows], float)
    print(f"SUMMARY {tag}: IoU {med('iou'):.4f} |phi| {100*med('err_phi', True):.2f} worst phi "
          f"{100*np.nanmax(np.abs(phi)):.2f} |A| {100*med('err_A', True):.2f} |V| {100*med('err_V', True):.2f} "
          f"|C| {100*med('err_C', True):.2f} | at mesh res 96: |A| {100*med('err_A_r96', True):.2f} "
          f"|phi| {100*med('err_phi_r96', True):.2f}", flush=True)
    for r in rows:
        print(f"  {r['name']:>3} IoU {r['iou']:.3f} A {100*r['err_A']:+.1f} V {100*r['err_V']:+.1f} "
              f"phi {100*r['err_phi']:+.1f} C {100*r['err_C']:+.1f} (res96 A {100*r['err_A_r96']:+.1f} "
              f"phi {100*r['err_phi_r96']:+.1f}) active {r['active']:.0f}", flush=True)


def write(path, rows):
    with open(path, "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=["name", *KEYS])
        wr.writeheader()
        wr.writerows([{"name": r["name"], **{k: r.get(k, np.nan) for k in KEYS}} for r in rows])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("grains")
    ap.add_argument("--config", default="default")
    ap.add_argument("--overrides", default="{}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", default="base,sharp")
    ap.add_argument("--n2", default="", help="also the oracle at these n (comma-separated, increasing), each split "
                    "from the one before, the first from --n2-variant's n=40 avatar")
    ap.add_argument("--n2-variant", default="sharp", help="the variant (settings, pool) of the larger-n fits")
    ap.add_argument("--samples", type=int, default=200000)
    ap.add_argument("--out", default="experiments/fit_angular/oracle")
    ap.add_argument("--reuse", action="store_true", help="read the stage fit from DIR/stage_CONFIG_sSEED.npz if there")
    ap.add_argument("--steps", type=int, default=0, help="override every variant's steps (smoke tests)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    grains = [g for g in GrainSet.load(args.grains).grains if g.mesh is not None]
    for g in grains:
        g.mesh, note = outer_shell(g.mesh, where=f"grain {g.name}")
        assert note == "" and g.mesh.volume > 0, (g.name, note)  # already the outer shell, outward
    cfg = serializer_config(args.config, json.loads(args.overrides))
    cache = out / f"stage_{args.config}_s{args.seed}.npz"
    hulls = [hull_from_config(g.points, cfg, normals=g.normals, seed=args.seed, name=g.name) for g in grains]
    if args.reuse and cache.exists() and args.overrides == "{}":
        z = np.load(cache)
        res = [{"k": z["k"][i], "centers": z["c"][i], "metrics": None} for i in range(len(grains))]
        print(f"# stage fit read from {cache}", flush=True)
    else:
        t0 = time.perf_counter()
        res = fit_grains(grains, cfg, seed=args.seed)
        print(f"# stage fit ({args.config} {args.overrides}, seed {args.seed}): {time.perf_counter() - t0:.0f} s", flush=True)
        for g, h, r in zip(grains, hulls, res):
            assert np.allclose(h.translation, r["translation"]) and np.isclose(h.scale, r["scale"]), g.name
        if args.overrides == "{}":
            np.savez(cache, k=np.stack([r["k"] for r in res]), c=np.stack([r["centers"] for r in res]))
    rows = []
    for g, h, r in zip(grains, hulls, res):
        m = measure(g, h, r["k"], r["centers"], cfg)
        if r["metrics"] is not None:
            for key in ("iou", "err_A", "err_V", "err_phi"):  # our measurement is the stage's report
                assert np.isclose(m[key], r["metrics"][key], rtol=1e-6, atol=1e-9), (g.name, key, m[key], r["metrics"][key])
        rows.append({"name": g.name, **m, "seconds": r["metrics"]["seconds"] if r["metrics"] else np.nan})
    summary(f"stage {args.config} seed {args.seed}", rows)
    write(out / f"stage_{args.config}_s{args.seed}.csv", rows)

    rng = np.random.default_rng([args.seed, 18])
    k0 = np.stack([r["k"] for r in res])
    c0 = np.stack([r["centers"] for r in res])
    t1 = time.perf_counter()
    band = max(VARIANTS[nm]["band"] for nm in args.variants.split(","))
    cands = [exact_candidates(frame_mesh(g.mesh, h), band=band, rng=rng) for g, h in zip(grains, hulls)]
    print(f"# exact labels: {time.perf_counter() - t1:.0f} s; node spacing (fitting frame) "
          f"{cands[0]['spacing']:.4f}; inside share x box volume / mesh volume: "
          + " ".join(f"{g.name}:{c['vol_check']:.4f}" for g, c in zip(grains, cands)), flush=True)
    done = {}
    for name in args.variants.split(","):
        v = dict(VARIANTS[name], **({"steps": args.steps} if args.steps else {}))
        P = [draw_pool(c, samples=args.samples, band=v["band"], tight=v["tight"], tight_share=v["tight_share"],
                       far=v["far"], rng=rng) for c in cands]
        Q, Y, n_far = np.stack([p[0] for p in P]), np.stack([p[1] for p in P]), P[0][2]
        t1 = time.perf_counter()
        k1, c1, curve = oracle_polish(k0, c0, Q, Y, n_far, v, args.seed)
        sec = (time.perf_counter() - t1) / len(grains)
        print(f"# oracle {name} {v}: {sec:.1f} s/grain; curve (step, loss at T1, misclassified, box IoU):", flush=True)
        for row in curve:
            print(f"  {row[0]:6d} {row[1]:.5f} {row[2]:.4f} {row[3]:.4f}", flush=True)
        print("  band points missed / added: start %.4f / %.4f, oracle %.4f / %.4f"
              % (*error_kinds(k0, c0, Q, Y, n_far), *error_kinds(k1, c1, Q, Y, n_far)), flush=True)
        rows = [{"name": g.name, **measure(g, h, k1[i], c1[i], cfg), "seconds": sec}
                for i, (g, h) in enumerate(zip(grains, hulls))]
        summary(f"oracle {name} n={k1.shape[1]} seed {args.seed}", rows)
        write(out / f"oracle_{name}_n{k1.shape[1]}_s{args.seed}.csv", rows)
        np.savez(out / f"oracle_{name}_n{k1.shape[1]}_s{args.seed}.npz", k=k1, c=c1)
        done[name] = (Q, Y, n_far, k1, c1)
    for n2 in [int(x) for x in args.n2.split(",") if x]:
        name = args.n2_variant
        v = dict(VARIANTS[name], **({"steps": args.steps} if args.steps else {}))
        Q, Y, n_far, k1, c1 = done[name] if n2 == int(args.n2.split(",")[0]) else last
        ks, cs = zip(*[split(k1[i], c1[i], n2, rng) for i in range(len(grains))])
        t1 = time.perf_counter()
        k2, c2, curve = oracle_polish(np.stack(ks), np.stack(cs), Q, Y, n_far, v, args.seed)
        sec = (time.perf_counter() - t1) / len(grains)
        print(f"# oracle {name} at n={n2}, split from n={k1.shape[1]}: {sec:.1f} s/grain; curve:", flush=True)
        for row in curve:
            print(f"  {row[0]:6d} {row[1]:.5f} {row[2]:.4f} {row[3]:.4f}", flush=True)
        print("  band points missed / added: oracle %.4f / %.4f" % error_kinds(k2, c2, Q, Y, n_far), flush=True)
        rows = [{"name": g.name, **measure(g, h, k2[i], c2[i], cfg), "seconds": sec}
                for i, (g, h) in enumerate(zip(grains, hulls))]
        summary(f"oracle {name} n={n2} seed {args.seed}", rows)
        write(out / f"oracle_{name}_n{n2}_s{args.seed}.csv", rows)
        np.savez(out / f"oracle_{name}_n{n2}_s{args.seed}.npz", k=k2, c=c2)
        last = (Q, Y, n_far, k2, c2)


if __name__ == "__main__":
    main()
