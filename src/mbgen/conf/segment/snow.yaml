defaults:
  - default
  - _self_
# Marker spacing for the snow scan (data=snow, lengths in voxels: grains are 8-20 voxels across;
# tests/test_segment.py::test_snow_scan_gives_plausible_table uses the same settings)
min_distance: 4.0
h: 1.0
