# Sweeps on one machine: Hydra's joblib launcher, one process per job.
# mbgen -m hydra/launcher=local_parallel data=ottawa_10,cobble_20
defaults:
  - joblib
# 2 cores here; each job's JAX work uses its own threads, so more jobs than cores only thrash
n_jobs: 2
backend: loky
prefer: processes
