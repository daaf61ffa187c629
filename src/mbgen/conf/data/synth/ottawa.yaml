# Ottawa-like grains (rounded quartz sand), lengths in µm. Calibrated against the real Ottawa table
# ../shared/data/sand-atlas/ottawa-0000009.csv by experiments/calibration/calibrate.py.
units: um
# equivalent diameter (6V/π)^(1/3): normal, clipped to [min, max] (µm)
diameter_mean: 503.0
diameter_std: 51.0
diameter_min: 250.0
diameter_max: 700.0
# base ellipsoid c/b (flatness) and b/a (elongation): normal, clipped to [ratio_min, 1]
flatness_mean: 0.765
flatness_std: 0.10
elongation_mean: 0.785
elongation_std: 0.115
ratio_min: 0.35
# Gaussian random field on the sphere, log-radius = Σ a_lm Y_lm, l in [degree_min, degree_max],
# angular power C_l ∝ l^(-spectral_slope), scaled so the pointwise std of log-radius is `roughness`;
# each grain draws its own roughness from a lognormal with this median and log-std
degree_min: 2
degree_max: 14
spectral_slope: 2.5
roughness: 0.075
roughness_log_std: 0.2
# non-star-shaped features: a fused lobe (smooth union) and a dent (a subtracted ball)
lobe_probability: 0.10
lobe_radius: [0.35, 0.55]   # of the grain's mean radius
lobe_offset: [0.75, 0.95]   # lobe centre distance from grain centre, of the local radius
lobe_blend: 0.08            # smooth-union width, of the mean radius (0: a sharp crease)
dent_probability: 0.20
dent_radius: [0.30, 0.50]   # of the mean radius
dent_depth: [0.05, 0.15]    # of the mean radius
# implicit-field grid nodes per axis for marching cubes (mesh detail)
resolution: 56
# lat-long table the field is tabulated on before interpolation (polar rows; azimuth has twice)
table_rows: 48
# XRCT-like volumes of these grains (mbgen.synth.volume.make_volume)
volume:
  shape: [128, 128, 128]   # voxels, axes (plane, row, column); gravity towards plane 0
  voxel_size: 16.0         # µm: ~31 voxels per grain diameter (the real table's scan used 7.3)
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
