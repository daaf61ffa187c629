# @package _global_
# Distribution annealer on vs off (paper §2.2, Fig. 3), on the 20 real stones.
#   mbgen -m experiment=ablation_annealer
defaults:
  - override /data: cobble_20
tracking:
  tags:
    study: ablation_annealer
hydra:
  sweeper:
    params:
      train.annealer.enabled: true,false
