# grain -> metaball avatar (paper Appendix A; SPEC §2). The best configuration measured
# (experiments/serialize_ga_vs_nlopt/README.md): interior seed + short GA + 3 rounds of Adam on the
# radial loss with anomaly cleaning between rounds + level calibration + occupancy polish.
n: 40
# serializer.n=auto: per grain, fit at n_min, then 2 n_min, ... up to n_max, and keep the first n
# whose |sphericity error| and |area error| against the true solid are both <= tolerance (grains
# with no true solid: the cloud's 95th-percentile distance to the surface <= tolerance * D_eq).
# Each grain's n is in fit_report.csv; avatars are padded with k = 0 to n_max.
n_min: 20
n_max: 160
tolerance: 0.02
# most hull points per grain (farthest-point subsampling)
m: 2000
seed: ${seed}
# scale k after the fit so the median of f over H is 1 (removes the piecewise loss's outward bias)
calibrate: true
# divide the centred points by their RMS radius so the optimiser sees O(1) numbers
normalise: true
# statistical outlier removal before subsampling (std <= 0: off); scans carry stray table points
outlier_neighbours: 8
outlier_std: 2.0
# removal of points inside the grain before subsampling (mbgen.serialize.hull.remove_hidden; views 0: off):
# a point goes when no one of hidden_views viewpoints around the cloud sees it (hidden point removal,
# radius 10^hidden_gamma) and it lies over hidden_gap x the cloud's length from every seen point
hidden_views: 0
hidden_gamma: 2.0
hidden_gap: 0.01
# give the scan's normals one outward orientation (mbgen.serialize.hull.orient_normals): flipped
# patches (points joined by neighbours whose normals agree to a dot product > orient_agree) are
# turned to face away from the centroid, stray points to agree with their orient_neighbours; when
# more than orient_inward_max of the normals still face in, each is turned away from the centroid.
# Scans set signs per patch or towards a camera (stone 3: 6.7 % turned in; stone 1: 35 %)
orient_normals: true
orient_neighbours: 10
orient_agree: 0.5
orient_inward_max: 0.1
# random: the paper's start (uniform inside the convex hull); interior: k-means of interior points
init: interior
# candidate grid points per axis for the interior seed
init_grid: 24
# share of the n control points seeded just inside edges and corners (where the scan's normals
# turn most; mbgen.serialize.init.edge_centres) instead of by k-means of the interior, and how
# deep inside (fitting frame, unit RMS radius); interior init only
init_edge_fraction: 0.0
init_edge_depth: 0.2
optimizer:
  # ga: GA (+ gradient search); nlopt: an NLopt global algorithm (+ gradient search)
  name: ga
  # NLopt global algorithm when name=nlopt: GN_CRS2_LM | GN_ISRES | GN_ESCH | G_MLSL_LDS
  algorithm: GN_CRS2_LM
  # local optimiser of G_MLSL_LDS and of the polish
  local: LD_LBFGS
  # objective evaluations of the NLopt global stage
  maxeval: 4000
  # wall-clock limit of one NLopt run (0: none)
  maxtime: 0
  # local NLopt polish (LD_LBFGS on the GS loss) after the gradient search
  polish: false
  polish_maxeval: 200
  # upper bound of k: k_max_factor * (RMS radius)^2
  k_max_factor: 0.1
ga:
  population: 16
  generations: 20
  c_m: 0.1
  c_c: 0.5
  sigma_x: 0.05
  sigma_k: 0.003
  k_init_max: 0.05
  chunk: 8
gs:
  # per round
  steps: 300
  lr: 0.003
  optimizer: adam
  # piecewise (paper Eq. 12) | mse (Eq. 10) | radial ((f^-1/2 - 1)^2): radial measured best
  loss: radial
  reduction: mean
  # the paper has 2 rounds (one cleaning); 3 rounds of 300 measured best on the real stones
  rounds: 3
  # constant (paper) or cosine decay over each round
  schedule: cosine
  # off-surface points at H ± offset · normal (fitting frame, unit RMS radius) with a hinge loss
  # that wants f ≥ 1 just inside and f ≤ 1 just outside; 0: off
  offset: 0.0
  offset_weight: 1.0
# occupancy polish after the calibration (an IoU surrogate, mbgen.serialize.occupancy): Adam on a
# logistic loss of log f against inside/outside labels of points around the surface, labelled by
# the hull normals (measured: stones median IoU 0.912 -> 0.923, seeds 0 and 1). enabled: false
# gives the earlier fit without it
occupancy:
  enabled: true
  steps: 300
  lr: 0.001
  # temperature of the logistic loss, in units of log f
  temperature: 0.1
  # labelled points per grain, and how many of them each step draws
  samples: 32000
  batch: 4000
  # near-surface points: a hull point + uniform offset in [-band, band]^3 (fitting frame, unit RMS radius)
  band: 0.15
  # share of the points uniform over the hull box instead
  far_fraction: 0.2
  # nearest hull points whose tangent planes vote on a label
  neighbours: 8
  # weight of the radial surface loss added to the occupancy loss (0: occupancy only)
  surface_weight: 0.0
  # weights of two terms at the scan's oriented points (mbgen.serialize.kernel.surface_misfit):
  # the mean squared distance ((f - 1)/|grad f|)^2 to the surface and the mean normal misfit
  # 1 + cos(grad f, n), on `surface_batch` hull points drawn per step (0: off)
  distance_weight: 0.0
  normal_weight: 0.0
  surface_batch: 500
  # weight of (A_avatar / A_cloud - 1)^2: both areas estimated on the labelled pool by the co-area
  # formula (a smoothed delta of width area_width, fitting frame, of the avatar's first-order
  # distance and of the cloud's tangent-plane distance; mbgen.serialize.occupancy.pool_area_weights),
  # the avatar's on area_batch pool points per step (0: off)
  area_weight: 0.0
  area_width: 0.02
  area_batch: 2000
# the fit report: avatar meshed at `resolution`, volume IoU on `iou_grid` nodes along the longest side;
# features: the relative error of every shape feature against the true solid, where there is one
# (err_A ... err_C in fit_report.csv; ~0.3 s per grain, a few s for an 80k-face scan);
# reconstruct: for a grain with no true solid, the avatar's A, V and sphericity against a screened
# Poisson reconstruction of its whole cloud at octree depth reconstruct_depth in a box reconstruct_box
# times the cloud's (1.5: room for the surface to close over a scan's hole) (recon_err_* columns;
# 3-7 s per stone; needs the optional pymeshlab, `pip install mbgen[recon]`, else NaN), and recon_gap,
# the share of its area farther than reconstruct_gap median point spacings from the cloud
metrics:
  resolution: 48
  iou_grid: 64
  features: true
  reconstruct: true
  reconstruct_depth: 8
  reconstruct_box: 1.5
  reconstruct_gap: 5.0
  # the fit summary names (and the stage warns of) grains fitted worse than these: the cloud's
  # 95th-percentile distance to the avatar surface over D_eq above flag_cloud_p95, or a volume IoU
  # against the true solid below flag_iou (the 20 stones' median p95 is ~3 %, stones 1 and 6 8-11 %)
  flag_cloud_p95: 0.05
  flag_iou: 0.9
# grains fitted at once (vectorised), and worker processes fitting batches in parallel, each on its own
# share of the cores (ottawa_100 on 2 cores: 153 s with 1, 109-121 s with 2; experiments/serialize_ga_vs_nlopt section 2)
batch: 8
workers: 1
shard: 0
num_shards: 1
