# Generating clones from the trained style-learner (paper §2.3, §3.4; SPEC §4).
count: 1000
seed: ${seed}
# `count` valid, novel clones are delivered: rounds of draws until that many are kept, at most
# max_draws in all (a clear error naming the acceptance rate when the cap comes first)
max_draws: 10000
# most candidates decoded and checked in one round
batch: 1000
# what z is drawn from (mbgen.latent_prior): standard, N(0, I) as in the paper; aggregate, the mixture
# of the parents' encoder posteriors q(z | x_i), each of width prior_scale x its sigma.
# Default aggregate x2 with factors=smoothed: z and the size/aspects come from one parent, because a z
# read with drawn aspects decodes rounder (clones' phi mean +1.6 % on ottawa_100, +2.4 % on cobble_20,
# KS rejecting phi and C in 13 of 72 seed-features over ottawa_10/100 and cobble_20, 3 seeds each;
# with this draw +0.6 / +1.0 % and 2 of 72), at a narrower CSF spread (std error -9 -> -15 / -22 %)
# and clones nearer their parents (experiments/clone_spread, "Why the clones are rounder")
# (a set of at most small_set.max_parents scans: prior, factors and select_spread are small_set's,
# conf/small_set/default.yaml)
prior: aggregate
prior_scale: 2.0
# how a size-factored / aspect-conditioned model's factors f = (log reach, aspects) are drawn beside z
# (mbgen.latent_prior): independent, from the parents' fitted normals apart from z (before issue #19);
# conditional, from the Gaussian conditional f | z of a joint normal of (z, f) fitted to the parents,
# z's covariance Cov(mu) + mean sigma^2 + factor_ridge * I; parent (prior=aggregate only), the picked
# parent's own f plus factor_jitter x the parents' std of each factor; smoothed (prior=aggregate only), the
# same shrunk towards the parents' mean by 1 / sqrt(1 + factor_jitter^2), so that each factor keeps the
# parents' mean and variance (mbgen.latent_prior)
factors: smoothed
factor_ridge: 0.0
factor_jitter: 0.5
# validity check on a grid fitted to each solid: reject empty solids and, when max_pieces is set,
# solids of more than max_pieces connected pieces (null: do not check connectedness). Pieces are
# screened at `resolution` and settled at `fine` (the export mesh's resolution; null: at
# `resolution`) for the solids the screen does not clear; a piece smaller than the grid is found
# by its control point (mbgen.generate.check_solids)
validate:
  resolution: 24
  coarse: 16
  fine: ${export.resolution}
  max_pieces: 1
# reject clones that copy a parent's shape (nearer it, size ignored, than copy_factor x the parents'
# median nearest-other-parent distance; the reference shapes are the parents' descriptors saved with
# the model), counted as rejected_copies: the product is for non-repeating grains
reject_copies: true
copy_factor: ${evaluate.novelty.copy_factor}
# which of the kept clones are delivered: matched, rounds of draws until select_pool x count are kept
# (or max_draws are drawn), then the `count` of them whose mesh aspect ratios, sphericity and log volume
# spread as the parents' do (mbgen.generate.select_matched: one-to-one, towards targets drawn around the
# parents' own, a smoothed bootstrap with a kernel of about select_jitter x their std that keeps their
# mean and covariance; null: a normal fitted to them); none, the first `count` kept. A pool that
# max_draws cuts short is chosen from as it is, with a warning (`pooled` in the metrics). Why: the decoder follows
# its aspects with a gain below 1, so the first clones kept spread less than the parents. Measured,
# 3 seeds each (std errors of CSF / D_ns, none -> matched): ottawa_290 -11 / -10 % -> -2 / -3 %,
# ottawa_100 -17 / -14 % -> -6 / -6 %, cobble_20 -24 / -13 % -> -10 / -7 %, ottawa_10 -19 / -18 % ->
# -13 / -9 %, KS rejecting no feature on any seed (before: phi and C on ottawa_100 and ottawa_290, CSF,
# phi and C once each on cobble_20, C once on the default data); it
# draws about 5x as many clones and meshes them, and on ottawa_10 the novelty check flags 2 of 3 seeds
# (experiments/clone_spread, "Targets around the parents")
select: matched
select_pool: 5.0
select_jitter: 0.5
# the pool's sizes and aspects (the decoder's factors) drawn with their deviations from the parents' mean
# times select_spread (z as drawn; mbgen.generate.widen_factors): a wider proposal reaches the flat and
# elongated tails that the decoder's gain below 1 leaves short, and the choice brings the delivered
# clones back to the parents' spread; 1: the draw's own. Sets of at most small_set.max_parents scans are
# drawn at 1.25 (conf/small_set/default.yaml; experiments/small_data, "Small sets: stopped on novelty, a wider pool")
select_spread: 1.0
# processes that mesh the pool for select=matched (spawned; 1: in the stage's own process): the
# evaluate stage's feature workers
workers: ${evaluate.workers}
# marching-cubes resolution of the STL meshes and picture strips
mesh_resolution: 48
# latent arithmetic (paper Figs. 4-6); parents are indices into train/model/latents.npz
arithmetic:
  enabled: true
  noise_parent: 0
  noise_sigmas: [0.0, 0.25, 0.5, 1.0, 2.0]
  pair: [0, 1]
  alphas: [0.0, 0.25, 0.5, 0.75, 1.0]
  # z3 + w (z1 - z2) with [z1, z2, z3]
  triple: [0, 1, 2]
  weights: [-1.0, -0.5, 0.0, 0.5, 1.0]
# targeted generation: clones whose features lie in the ranges (feature names of mbgen.features, or
# sphericity / volume / area / circularity / corey), along attribute directions plus rejection
targeted:
  enabled: true
  ranges:
    sphericity: [0.9, 1.0]
  count: 20
  max_candidates: 400
  # candidates decoded per round
  batch: 100
  # how far along the attribute direction candidates are drawn (0: plain rejection from the prior)
  strength: 1.0
  # parents in the top / bottom quantile of a feature define its direction
  quantile: 0.25
  # clones drawn in the picture strip
  strip: 6
# split drawing and checking many clones across jobs: shard i of num_shards draws its own
# ceil(count / num_shards) valid clones into generate/parts/ and stops; a plain run (num_shards: 1)
# then joins the shards' parts in shard order and goes on (README, "Sweeps and clusters")
shard: 0
num_shards: 1
