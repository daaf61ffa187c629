defaults:
  - default
  - override synth: cobble
  - _self_
# 20 cobble-like synthetic stones (metres), the synthetic twin of the real cobble_20 set.
name: cobble_synth
source: synthetic
population: cobble
count: 20
units: m
voxel_size: 0.001
