# MLflow. The default store is an embedded SQLite file in the working folder.
enabled: true
uri: sqlite:///${paths.work_dir}/mlflow.db
artifact_location: ${paths.work_dir}/mlartifacts
experiment: mbgen
# when the server at `uri` cannot be reached: fail at start (false) or use the local store (true)
fallback_to_local: false
# seconds to wait for a remote server before giving up
connect_timeout: 10
# extra tags on the parent run (e.g. sweep: my-study)
tags: {}
# the `study` tag that `python -m mbgen.report --study NAME` reads back: mbgen -m tracking.study=NAME ...
study: null
# the parent run's name; null: the command's overrides (data=ottawa_10,train.beta=0.5), or "default"
run_name: null
# metrics (<stage>/<name>; `*` stays within one part) that the parent run carries beside its
# children: the fit against the true solids, the clones' feature errors, the prior check, times, and
# whether the train / generate stages ran the small set's settings (1) or the composed ones (0)
headline:
  - serialize/grains
  - serialize/median_*
  - serialize/p10_iou
  - serialize/truth_solids
  - train/recon
  - train/kl
  - train/active_units
  - train/steps
  - train/small_set
  - generate/sampled
  - generate/clones
  - generate/rejected
  - generate/acceptance_rate
  - generate/small_set
  - evaluate/n
  - evaluate/unmeasurable
  - evaluate/*/mean_err
  - evaluate/*/std_err
  - evaluate/*/ks
  - evaluate/*/ks_p
  - evaluate/*/w1
  - evaluate/mean_*
  - evaluate/novelty/*
  - prior_check/collapse
  - prior_check/location_mismatch
  - prior_check/scale_mismatch
  - prior_check/not_converged
  - prior_check/active_units
  - "*/seconds"
