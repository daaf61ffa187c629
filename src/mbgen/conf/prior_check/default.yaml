# Prior check (SPEC §6, mbgen.prior): is the aggregate posterior of the encoded parents the paper's
# N(0, I) prior (generate.prior=standard; the default generate.prior=aggregate draws from that
# aggregate posterior itself)? It also flags collapse. One NumPyro model for all latent dimensions, NUTS.
chains: 4
warmup: 500
samples: 500
# one CPU device: vectorized (all chains in one jitted loop) or sequential; parallel needs
# numpyro.set_host_device_count called before JAX starts, which mbgen never does at import
chain_method: vectorized
seed: ${seed}
# aggregate: fit N(loc, scale) to the mixture of encoder posteriors (scale² = Var μ + mean σ²);
# marginal: μ_i ~ N(loc, √(scale² + σ_i²)), the measurement-error reading (see mbgen.prior.model)
likelihood: aggregate
# weak priors: loc ~ Normal(0, .), scale ~ HalfNormal(.)
loc_prior_scale: 5.0
scale_prior_scale: 5.0
# equal-tailed posterior interval mass for the loc/scale checks and plots
interval_mass: 0.95
# a data-set flag needs more dims outside their interval than Binomial(D, 1 - mass) gives at 1 - alpha
familywise_alpha: 0.01
# active unit: Var_i(mu_id) > this (Burda et al. 2016, IWAE §5.2)
active_threshold: 0.01
# collapse: fewer than this fraction of dims active, or mean per-grain KL below collapse_kl (nats) in every dim
collapse_fraction: 0.02
collapse_kl: 0.01
# convergence report: not_converged when any R-hat > max_rhat or any ESS < min_ess
max_rhat: 1.05
min_ess: 100
ppc:
  # clones decoded per source (prior N(0, I) vs fitted aggregate); 0 switches the check off
  clones: 64
  # marching-cubes resolution of the clones' meshes
  resolution: 48
