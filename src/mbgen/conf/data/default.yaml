# The generator knobs of the population (conf/data/synth/<population>.yaml) land in `synth`.
defaults:
  - synth: ottawa
  - _self_

# The embedded default data set: Ottawa-like synthetic grains made from a seed (nothing is downloaded).
name: default
# synthetic | meshes | clouds | volume | labels
source: synthetic
# synthetic population (mbgen.synth): ottawa | cobble
population: ottawa
count: 24
# a file or folder of your own grains/scan (source meshes, clouds, volume or labels)
path: null
# length unit of every coordinate downstream
units: um
# voxel edge length in `units` (volumes and labelled volumes only)
voxel_size: 7.3
# raw binary volumes: shape (planes, rows, columns), numpy dtype and byte order
raw:
  shape: null
  dtype: null
  order: C
# drop grains under this many voxels / surface points when loading labelled volumes
min_voxels: 100
# surface points kept per grain when reading meshes and clouds (serialize subsamples to serializer.m)
max_points: 20000
seed: ${seed}
# multiplies every length read from files (mesh / cloud coordinates, voxel_size) to give `units`,
# e.g. 1000 to read files in metres as mm; recorded in segment/grains.npz
scale: 1.0
# a grain file that cannot be read (an open mesh, a malformed file): stop (fail) or leave it out
# with a warning and a line in segment/skipped.csv (skip)
on_error: fail
# none | largest_component: a mesh with open pieces or a second solid keeps its largest closed piece
repair: none
