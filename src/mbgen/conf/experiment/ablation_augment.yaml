# @package _global_
# Augmentation ablation (paper §3.2): rotations (9 extra views, the paper's x10, or none) x shuffling on/off.
#   mbgen -m experiment=ablation_augment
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
    study: ablation_augment
hydra:
  sweeper:
    params:
      train.augment.rotations: 0,9
      train.augment.shuffle: true,false
