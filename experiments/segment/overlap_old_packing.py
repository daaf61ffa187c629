"""How much the meshes of touching grains overlapped in the voxel-centre packing of main 68541aa (and up to 8ad68ec).

    git worktree add /tmp/mbgen_68541aa 68541aa
    PYTHONPATH=/tmp/mbgen_68541aa/src python experiments/segment/overlap_old_packing.py --kind plate

That packing stopped a grain at its first voxel-centre contact and summed partial-volume fractions
capped at 1 (`_add_clipped`); this wraps that function to add up what the cap removed, i.e. the
volume (in voxels) where two grains' meshes overlap. The volume is whole.py's (seed 0, 40 grains,
margin 3). With the current packing (grains stop where their surfaces touch) there is no
`_add_clipped` and the script says so.
"""

from __future__ import annotations

import argparse

import numpy as np

import mbgen.synth.volume as V
from mbgen.synth.grains import make_grains


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", default="plate")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if not hasattr(V, "_add_clipped"):
        raise SystemExit("this mbgen packs grains by their surfaces (no _add_clipped): run it on 68541aa")
    lost = []
    orig = V._add_clipped

    def counted(target, values, offset):
        src, dst = [], []
        for o, n, size in zip(offset, values.shape, target.shape):
            a, b = max(0, -o), min(n, size - o)
            src.append(slice(a, b))
            dst.append(slice(o + a, o + b))
        lost.append(float(np.clip(target[tuple(dst)] + values[tuple(src)] - 1.0, 0, None).sum()))
        orig(target, values, offset)

    V._add_clipped = counted
    p = V.volume_params(args.kind)
    s_grains, s_pack, _ = np.random.SeedSequence(args.seed).spawn(3)
    grains = make_grains(args.kind, 40, seed=s_grains)
    labels, fraction, placed = V.pack_grains(grains, tuple(p["shape"]), p["voxel_size"], rng=np.random.default_rng(s_pack),
                                             tries=p["tries"], margin=3, supersample=p["supersample"],
                                             settle_steps=p["settle_steps"])
    touching = sum(v > 0 for v in lost)
    print(f"{args.kind} seed {args.seed}: {len(placed)} grains placed; {touching} overlap the pile; "
          f"overlap volume {sum(lost):.1f} voxels in all, largest {max(lost):.1f}")


if __name__ == "__main__":
    main()
