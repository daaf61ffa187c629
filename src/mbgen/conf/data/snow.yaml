defaults:
  - default
  - _self_
# A real greyscale XRCT scan of snow grains (spam's test data, 100³ uint16): segmented by the
# segment stage. The scan's voxel size is not recorded with it, so lengths are in voxels.
#   mbgen data=snow segment=snow stages=[segment]
name: snow
source: volume
path: ${paths.shared_data}/xrct/snow.tif
units: voxel
voxel_size: 1.0
min_voxels: 100
