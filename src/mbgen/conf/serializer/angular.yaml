# Issue #18 (avatars as angular as the scans), the best measured on the 8 stones with meshes at
# n = 40 (experiments/fit_angular/README.md): the default fit with half of the control points
# seeded just inside edges and corners instead of by k-means of the interior, and a sharper
# occupancy polish (temperature 0.05 instead of 0.1). Same cost as the default. It narrows the
# sphericity and area gap (one seed) but does not close it, so it is not the default yet.
defaults:
  - default
  - _self_
init_edge_fraction: 0.5
occupancy:
  temperature: 0.05
