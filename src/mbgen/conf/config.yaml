# mbgen: the default run. `mbgen` runs every stage on the embedded (synthetic, seeded) data set.
# Each group folder holds one file per choice; pick one with e.g. `mbgen data=cobble_20`.
# The schema (mbgen.config.AppConfig, stored as base_config) comes first: every file merged on top
# of it is type-checked as Hydra composes.
defaults:
  - base_config
  - paths: default
  - data: default
  - segment: default
  - serializer: default
  - model: vae
  - train: default
  - generate: default
  - evaluate: default
  - prior_check: default
  - tracking: default
  - export: default
  - experiment: null
  - _self_

# stages run in this order, in one run folder
stages: [segment, serialize, train, generate, evaluate, prior_check]
# null: Hydra's output folder for this run; a path: re-use an earlier run's artefacts
run_dir: null
seed: 0
progress: true
# a finished stage whose inputs changed since it ran: stop with an error (fail) or redo it (rerun)
on_stale: fail

# run folders go under outputs/ in the folder mbgen starts in (relative: the sweep's parent process
# resolves these before any job's runtime paths exist)
hydra:
  run:
    dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
