# @package _global_
# Size factoring and slot matching in the style-learner (train.size, train.slots), 1,000 clones each:
#   mbgen -m experiment=vae_size                                   # defaults (factored, matched) on both sets
#   mbgen -m experiment=vae_size data=cobble_20 train.slots=sorted  # one change undone
#   mbgen -m experiment=vae_size data=cobble_20 train.size=joint
# then: python -m mbgen.report --study vae_size --vary data.name train.size train.slots train.steps ...
tracking:
  tags:
    study: vae_size
generate:
  count: 1000
hydra:
  sweeper:
    params:
      data: cobble_20,ottawa_100
