# Plate-like grains (mbgen.synth.shapes): flat ellipsoids, e.g. mica flakes or shell fragments;
# lengths in µm. Their distance map is a flat ridge (a plateau) across the plate.
shape: plate
units: um
# length tip to tip (µm): normal, clipped to [min, max]
length_mean: 720.0
length_std: 70.0
length_min: 500.0
length_max: 950.0
# middle / long semi-axis and short / long semi-axis, uniform
breadth: [0.65, 1.0]
thickness: [0.22, 0.35]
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
