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
  - override hydra/callbacks: sweep_summary
  - _self_

# stages run in this order, in one run folder
stages: [segment, serialize, train, generate, evaluate, prior_check]
# null: Hydra's output folder for this run; a path: re-use an earlier run's artefacts
run_dir: null
seed: 0
progress: true
# JAX's compiled programs are kept here (a folder per machine kind) and loaded by later runs on this
# machine instead of compiled again (null: off; JAX_COMPILATION_CACHE_DIR, if set, wins)
compile_cache: ~/.cache/mbgen/jax
# a finished stage whose inputs changed since it ran: stop with an error (fail) or redo it (rerun)
on_stale: fail
# a set of at most max_parents scans is trained and drawn with these instead of the train / generate
# settings as composed (mbgen.config.for_parents; the stages log what they changed, the model records it).
# On a few dozen grains the VAE learns its parents as a lookup: the composed draw rejects 38-48 % of draws
# as copies on the 10- and 20-grain sets and the kept clones sit near their parents. Stopped on novelty,
# drawn from N(0, I) with the factors read through z, and chosen from a pool with 1.25 x wider factors,
# 3-7 % are rejected on 10, 20 and 24 scans (3 seeds each), the clones sit farther from their parents
# (shape NN ratio 0.65-0.76 against 0.46-0.59), every std error is within 10 % on 20 and 24 scans, and
# ottawa_10's CSF spread is 16 % short (13 % composed). From 50 scans on that draw's clones come out rounder (C mean +0.5 to
# +0.7 %) and KS tells C apart in some seeds; the bar sits between 24 and 50 (experiments/small_data,
# "Small sets: stopped on novelty, a wider pool"). 0: every set as composed
small_set:
  max_parents: 30
  # train.novelty_stop.enabled, its checks drawing as prior / factors below
  novelty_stop: true
  inactive: park
  prior: standard
  factors: conditional
  select_spread: 1.25

# run folders go under outputs/ in the folder mbgen starts in (relative: the sweep's parent process
# resolves these before any job's runtime paths exist). The `mbgen` command replaces both with a
# folder it makes itself, so that no two runs can share one (mbgen.cli.new_folder).
hydra:
  run:
    dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  # log lines go to stderr, so that stdout carries the run summary alone
  job_logging:
    handlers:
      console:
        stream: ext://sys.stderr
    loggers:
      # JAX says at INFO on every CPU-only start that it found no TPU; its warnings still show
      jax._src.xla_bridge:
        level: WARNING
  help:
    app_name: mbgen
    template: |
      mbgen: metaball avatars of soil grains, a VAE that learns their style, and new grains from it.

      Usage:
        mbgen [key=value ...]            run the stages in `stages` in a new run folder
        mbgen STAGE [key=value ...]      run one stage; bare keys belong to its group
                                         (mbgen export format=vtk run_dir=R)
        mbgen -m key=a,b [key=value ...] a sweep: one run per combination
        mbgen --cfg job [key=value ...]  print the composed config instead of running
        -v, --verbose                    full tracebacks on errors (or HYDRA_FULL_ERROR=1)

      Stages, in run order, and the stages whose artefacts each reads:
      ${mbgen.stages:}

      Top-level keys:
        stages=[...]       the stages to run (default: segment,serialize,train,generate,evaluate,prior_check)
        run_dir=R          run in (or continue) the run folder R instead of a new one
        on_stale=fail      what to do when an earlier stage changed after a later one ran: fail | rerun
        seed=0  progress=true

      Config groups (group=option):
      $APP_CONFIG_GROUPS
      Examples:
        mbgen data=cobble_20
        mbgen stages=[segment] data.count=2 tracking=off
        mbgen stages=[train,generate] run_dir=outputs/runs/FOLDER train.steps=5000
        mbgen -m hydra/launcher=local_parallel seed=1,2,3
        mbgen -m seed=1,2 tracking.study=seeds   (summary.md in the sweep folder; then
                                                  python -m mbgen.report --study seeds)

      Hydra's own options: mbgen --hydra-help
