# @package _global_
# Distribution annealer on vs off (paper §2.2, Fig. 3), on the 20 real stones.
#   mbgen -m experiment=ablation_annealer
defaults:
  - override /data: cobble_20
# 300 clones (and 300 per baseline) per run keep the whole study within ~15 minutes on 2 cores
generate:
  count: 300
# the ablation measures the 20,000-step training it was built for: the stones are a small set, whose
# early stop would end the runs at 3,000-13,000 steps (conf/small_set/default.yaml)
small_set:
  max_parents: 0
tracking:
  tags:
    study: ablation_annealer
hydra:
  sweeper:
    params:
      train.annealer.enabled: true,false
