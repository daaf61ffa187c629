# evaluate: shape features of parents, clones and baselines, and their comparison (SPEC §5).
# Mesh of each avatar's f = 1 surface: marching-cubes cells along its longest side.
resolution: 48
# search for the largest projection (A_p, P_p): lattice axes on the half sphere, separate best
# ones refined, true-shadow evaluations per refinement, scan lines across the shadow
directions: 128
candidates: 2
refine_evals: 40
scanlines: 512
# feature worker processes (spawned; 1: in the stage's own process)
workers: 2
# clones measured per chunk: each chunk is written to evaluate/parts/ when done, so a run resumes
# after an interruption; shard i of num_shards measures chunks i, i + N, ... only (a cluster array
# job), and a plain run (num_shards: 1) then merges them and writes the comparison
chunk: 1000
shard: 0
num_shards: 1
seed: ${seed}
novelty:
  # compare control-point sets in their principal-axis frames (ignores rotations)
  canonical: true
  # a generated avatar is a copy when nearer a parent than copy_factor x the median
  # parent-to-nearest-other-parent distance; the population is flagged above max_copy_rate
  # copies, or when its median nearest-parent distance is under min_nn_ratio of the parents'
  copy_factor: 0.25
  max_copy_rate: 0.05
  min_nn_ratio: 0.5
baselines:
  # valid avatars per baseline, at most as many as clones (null: as many as clones). Baselines pass the clones' validity
  # check and are drawn until this many are kept; only ~1 in 6 gaussian draws is one solid, so
  # as many as the default run's 1,000 clones took 13 of its minutes (2026-12-16, f907185)
  count: 200
  gaussian:
    enabled: true
    # fraction of the descriptors' variance kept by the PCA model
    variance: 0.999
  jitter:
    enabled: true
    # centre noise as a fraction of each parent's reach sqrt(sum k); log-normal k noise alike
    scale: 0.05
plots:
  # matplotlib formats of the density figures; [] draws none (each figure costs seconds)
  formats: [png, pdf]
  bins: 30
