# @package _global_
# Distribution annealer on vs off (paper §2.2, Fig. 3), on the 20 real stones.
#   mbgen -m experiment=ablation_annealer
defaults:
  - override /data: cobble_20
# 300 clones (and 300 per baseline) per run keep the whole study within ~15 minutes on 2 cores
generate:
  count: 300
tracking:
  tags:
    study: ablation_annealer
hydra:
  sweeper:
    params:
      train.annealer.enabled: true,false
