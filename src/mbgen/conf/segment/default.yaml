# volume -> one mask per grain (data.source: volume); meshes, clouds and labelled volumes are only
# read, and synthetic grains made, into segment/grains.npz
denoise: gaussian      # none | gaussian | median | nl_means
denoise_sigma: 1.0     # voxels (Gaussian σ; median size 2·round(σ)+1)
threshold: otsu        # otsu | a grey value; grains are the voxels above it
fill_holes: true
min_speck_voxels: 64   # connected pieces with fewer voxels are removed before splitting
watershed: true
# markers of the distance-transform watershed; peak_local_max splits touching synthetic Ottawa
# grains best (experiments/segment), h_maxima is the classic alternative
markers: peak_local_max  # h_maxima | peak_local_max
h: 60.0                # h-maxima height of the distance map, in `data.units`
min_distance: 120.0    # peak_local_max spacing between markers, in `data.units` (~ half a grain radius)
drop_border: true      # drop grains cut by the volume's faces
min_voxels: ${data.min_voxels}
