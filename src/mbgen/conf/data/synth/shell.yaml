# Shelly grains (mbgen.synth.shapes): ellipsoidal shells, closed (hollow), perforated by round
# holes through one wall, or open (a half shell, a cup); lengths in µm. The distance map of a wall
# has no single peak, and a hollow grain's void must not split it.
shape: shell
units: um
# length tip to tip (µm): normal, clipped to [min, max]
length_mean: 700.0
length_std: 70.0
length_min: 500.0
length_max: 900.0
# middle / long and short / long outer semi-axis, uniform
breadth: [0.75, 1.0]
height: [0.6, 0.85]
# wall thickness, of the shortest outer semi-axis, uniform
wall: [0.35, 0.5]
# closed, perforated, open
style_probability: [0.34, 0.33, 0.33]
# holes per perforated shell and their radius, of the shorter of the two lateral semi-axes
holes: [1, 3]
hole_radius: [0.25, 0.45]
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
