# Training the style-learner (paper §2.2, §3.1). The model sizes are in conf/model/vae.yaml.
# Adam steps. 20000 measured better than 10000 on the stones and Ottawa-100 (clones' CSF, D_ns and
# sphericity std errors 16-23 % against 19-30 %, experiments/vae_size/steps.md); 3.5-5 min at the
# paper's sizes on 2 shared cores
steps: 20000
batch_size: 64
learning_rate: 1.0e-4
seed: ${seed}
# input standardisation fitted on the (augmented) training set: channel (one mean/std per k, x, y, z;
# the same under any permutation of control points, so it suits shuffling) | feature (one per input)
standardize: channel
# factored: the VAE learns shapes at unit reach r = sqrt(sum k) and each clone gets its own size (a
# log-normal fitted to the parents' reaches, vae.data.Standardizer, or its parent's: generate.factors); joint: physical descriptors, as in
# the paper. Factored measured best: a decoder's blends of parents shrink the size spread
# (experiments/vae_size)
size: factored
# matched: each grain's control points put in the slots of a template fitted to the parents (Hungarian
# matching, vae.data.match_slots), so slot i is one region of every grain; sorted: slots ordered
# along the long axis only. Matched measured best (experiments/vae_size/ablation.md)
slots: matched
# matched slots: weight w of each blob's radius sqrt(k) beside its position in the matching
# (points (x, y, z, w*sqrt(k)), vae.data.match_slots); 0 matches positions only
slot_radius: 0.0
# aspect: a conditional VAE whose decoder reads each grain's aspect ratios (log spreads of its
# control points along the 2nd and 3rd principal axes over the 1st, vae.data.principal_aspects)
# beside z, each clone's from a normal fitted to the parents' or its parent's (generate.factors); none: the paper's VAE.
# Aspect measured best: on the stones the clones' CSF / D_ns / sphericity std errors 5.5 / 7.9 / 9.0 %
# against 26.7 / 22.4 / 29.8 % unconditional (experiments/vae_size/probe.md, clones from z ~ N(0, I)). aspect_sphericity: the
# aspects and the avatar's sphericity (logit phi, vae.data.aspects_and_sphericity), drawn jointly
condition: aspect
# std of Gaussian noise added to the (standardised) conditions in training; 0: none
condition_noise: 0.0
# control points of weight k <= 0 (none of the solid): keep, their serialized positions; park, each
# moved onto its grain's nearest active point (vae.data.park_inactive; the same solids), so that the
# small weight the decoder gives such a slot lies inside the grain, not out as a detached speck
# (experiments/small_data, "cobble_20: why clones come in pieces")
# (a set of at most small_set.max_parents scans: park, novelty_stop on, and at most small_set.stretch_max_parents
# scans 9 stretched copies; conf/small_set/default.yaml)
inactive: keep
# weight of the reconstruction term; 1 is exactly the paper's Eq. 2 (see mbgen.vae.train.vae_loss).
# On standardised descriptors Eq. 2 prices one unit of mean squared error like one nat of KL and
# the model collapses to the mean grain (experiments/vae_annealer_ablation); 1000 measured best of
# 1, 100, 1000, 10000 on the default data (clone feature mean errors 1-15 %, see the closing notes)
recon_weight: 1000.0
# steps folded into one compiled call (lax.scan); checkpoints fall on multiples of it
scan_steps: 100
# write train/checkpoint.npz every this many steps (0: only at the end); an interrupted run resumes from it
checkpoint_every: 1000
# distribution annealer: beta on the KL term rises 0 -> 1 over `steps`; enabled=false keeps beta = 1
annealer:
  enabled: true
  steps: 1000
  # linear | cyclical (cycles ramps within `steps`, each rising over the first `ratio` of its cycle)
  schedule: linear
  cycles: 4
  ratio: 0.5
augment:
  # random rotations per grain of the control-point coordinates (9: the paper's x10 data); 0 turns it off.
  # Off by default: descriptors are put in each grain's principal frame (vae.data.orient_descriptors),
  # and rotated copies undo that, which the decoder answers with balls
  rotations: 0
  # a fresh random permutation of the control points each time a sample is drawn (paper §3.2); off
  # by default: slots are ordered along the grain's long axis, and shuffling leaves the decoder no
  # order to reconstruct (reconstruction stays at the mean predictor's, experiments/vae_annealer_ablation)
  shuffle: false
  # copies per grain stretched along its principal axes, volume kept, by exp(stretch x (e - mean e)),
  # e ~ N(0, I) per axis (mbgen.vae.data.augment_stretches; 0: off). Not the paper's: it changes the
  # solid (the spheres keep their radii), to show an aspect-conditioned decoder each grain at several aspects.
  # Off: with 9 copies at 0.1 ottawa_10's CSF std error went from -13 to -6 %, but the novelty check flagged
  # every seed of ottawa_10 and cobble_20 and C spread 10 % too wide on cobble_20 (experiments/clone_spread,
  # "Stretched copies in training"). A set of at most small_set.stretch_max_parents (20) scans gets 9 with
  # the novelty stop, which keeps the copies out (conf/small_set/default.yaml)
  stretches: 0
  stretch: 0.1
# early stopping on novelty (mbgen.vae.train.NoveltyStopConfig): every `every` steps a fixed set of
# `draws` prior draws is decoded; training stops at the first check where more than max_copy_rate
# of them copy a parent (generation's copy filter) and keeps the model of the last check under it.
# On a dozen grains longer training draws more copies (experiments/small_data)
novelty_stop:
  enabled: false
  every: 1000
  draws: 256
  max_copy_rate: 0.05
  copy_factor: ${evaluate.novelty.copy_factor}
  # the checks draw as the generate stage draws (an aggregate prior: around the posteriors the model
  # being trained gives the parents at that check)
  prior: ${generate.prior}
  prior_scale: ${generate.prior_scale}
  factors: ${generate.factors}
  factor_jitter: ${generate.factor_jitter}
  factor_ridge: ${generate.factor_ridge}
