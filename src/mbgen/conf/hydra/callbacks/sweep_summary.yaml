# After a sweep (mbgen -m ...): summary.csv / summary.md in the sweep folder, one row per job with
# its overrides and headline metrics, logged to a sweep run in MLflow (mbgen.sweep_summary).
# Off: mbgen -m ~hydra/callbacks ...
sweep_summary:
  _target_: mbgen.sweep_summary.SweepSummary
