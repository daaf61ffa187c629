# volume -> one mask per grain (skipped for meshes, clouds and synthetic grains)
denoise: none          # none | gaussian | median | nl_means
denoise_sigma: 1.0     # voxels
threshold: otsu        # otsu | a number in the volume's units
fill_holes: true
min_speck_voxels: 64
watershed: true
markers: h_maxima      # h_maxima | peak_local_max
h: 1.0                 # h-maxima height, in `data.units`
min_distance: 20.0     # peak_local_max footprint, in `data.units`
drop_border: true
min_voxels: ${data.min_voxels}
