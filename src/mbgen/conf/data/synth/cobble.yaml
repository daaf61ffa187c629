# Cobble-like stones (the paper's cobble data set; the real ones are ../shared/data/stones-eesd20,
# 8 to 21 cm long), lengths in metres: rounder surfaces and a flatter, more varied form than sand.
units: m
diameter_mean: 0.085
diameter_std: 0.022
diameter_min: 0.045
diameter_max: 0.15
flatness_mean: 0.62
flatness_std: 0.14
elongation_mean: 0.75
elongation_std: 0.12
ratio_min: 0.3
degree_min: 2
degree_max: 10
spectral_slope: 3.0
roughness: 0.04
roughness_log_std: 0.3
lobe_probability: 0.05
lobe_radius: [0.35, 0.5]
lobe_offset: [0.7, 0.9]
lobe_blend: 0.1
dent_probability: 0.15
dent_radius: [0.3, 0.5]
dent_depth: [0.04, 0.1]
resolution: 56
table_rows: 48
volume:
  shape: [128, 128, 128]
  voxel_size: 0.003        # m: ~28 voxels per stone diameter
  tries: 12
  settle_steps: 50         # downhill lateral slides after landing (settling)
  margin: 1
  supersample: 3
  background: 13800.0
  grain: 31800.0
  psf_sigma: 1.0
  noise_sigma: 2000.0
  dtype: uint16
