defaults:
  - default
  - _self_
# The 20 real scanned stones (eesd-epfl/spherical-harmonics), PLY point clouds with normals, metres.
name: cobble_20
source: clouds
path: ${paths.shared_data}/stones-eesd20
units: m
# closed meshes of 8 of the stones, the ground truth for fit IoU
truth_meshes: ${paths.shared_data}/stones-eesd20/meshes
