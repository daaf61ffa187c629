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
  - small_set: default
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
