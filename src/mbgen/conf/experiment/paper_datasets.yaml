# @package _global_
# The paper's study: its four data sets end to end, 1,000 clones each.
#   mbgen -m experiment=paper_datasets
# then: python -m mbgen.report --study paper_datasets --out experiments/paper_datasets/RESULTS.md
tracking:
  tags:
    study: paper_datasets
generate:
  count: 1000
hydra:
  sweeper:
    params:
      data: ottawa_290,ottawa_100,ottawa_10,cobble_20
