# Rod-like grains (mbgen.synth.shapes): capsules, e.g. spicules, foraminifera spines, rod-shaped
# bioclasts; lengths in µm. A distance-transform watershed sees a ridge along each one.
shape: rod
units: um
# length tip to tip (µm): normal, clipped to [min, max]
length_mean: 760.0
length_std: 80.0
length_min: 500.0
length_max: 1000.0
# length / width, uniform
aspect: [2.5, 4.5]
# marching-cubes grid nodes along the longest axis
resolution: 96
# XRCT-like volumes of these grains (mbgen.synth.volume.make_volume), as for ottawa.yaml
volume:
  shape: [160, 160, 160]   # voxels, axes (plane, row, column); gravity towards plane 0
  voxel_size: 10.0         # µm: walls and rods ≥ 7 voxels thick, wider than a blurred contact neck
  tries: 12                # lateral drop positions tried per grain; the lowest resting wins
  settle_steps: 50         # downhill lateral slides after landing (settling)
  margin: 1                # empty voxels between grains and the box faces
  supersample: 3           # partial volume: 3³ sub-samples per voxel
  # grey values like the real scan xrct/snow.tif (uint16): background, grain, noise std
  background: 13800.0
  grain: 31800.0
  psf_sigma: 1.0           # Gaussian point-spread function, voxels
  noise_sigma: 2000.0
  dtype: uint16
