# volume -> one mask per grain (data.source: volume); meshes, clouds and labelled volumes are only
# read, and synthetic grains made, into segment/grains.npz
denoise: gaussian      # none | gaussian | median | nl_means
denoise_sigma: 1.0     # voxels (Gaussian σ; median size 2·round(σ)+1)
threshold: otsu        # otsu | a grey value; grains are the voxels above it
fill_holes: true       # fill voids enclosed by solid before splitting (hollow grains split like full ones)
min_speck_voxels: 64   # connected pieces with fewer voxels are removed before splitting
watershed: true
# markers of the distance-transform watershed: snow (PoreSpy's SNOW peaks, scale-free: each
# marker's depth is its spacing), peak_local_max (spacing min_distance) or h_maxima (height h)
markers: snow          # snow | peak_local_max | h_maxima
peak_window: 9         # snow: edge (voxels) of the cube window in which a marker is a maximum
h: 60.0                # h-maxima height of the distance map, in `data.units`
min_distance: null     # peak_local_max spacing, in `data.units`; null: the median SNOW marker depth
# split (markers, watershed, merge, fragment check) on the voxels brighter than this share of the
# way from the threshold to the solid's median grey: a contact between grains is dimmed by the gap
# between their surfaces, so it opens even where it is above the threshold; 0: split the whole mask
split_level: 0.8
# merge regions the watershed cut out of one grain: neighbours whose cut is at least this share
# as deep as the thinner of them (a contact neck is much thinner than its grains); dimensionless
merge: true
merge_ratio: 0.8
# join each region that is a piece by the fragment check (more than fragment_share_max of its
# boundary against deep solid of other regions) to the neighbour holding most of that boundary,
# never to one more than join_depth_ratio times as thick or thin (a thin wall lying on a thick grain);
# off by default (experiments/segment/README.md, "Joining the pieces of thin walls")
join_pieces: false
join_depth_ratio: 2.0
fill_pores: true       # each grain keeps the voids it encloses; grains.csv reports its porosity
# fragment check: a grain with more than fragment_share_max of its boundary against solid at
# least fragment_depth voxels from void is a piece of a grain (counted; dropped if drop_fragments)
fragment_depth: 3.0
fragment_share_max: 0.05
drop_fragments: true
drop_border: true      # drop grains cut by the volume's faces, whole (after merging)
border_ratio: 0.6      # ... and regions joined to them by a cut this deep (a share of the thinner side)
min_voxels: ${data.min_voxels}
