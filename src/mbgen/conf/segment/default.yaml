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
# snow: edge (voxels) of the cube window in which a marker is a maximum; 5 gives a thin wall about
# twice the markers of 9, so a thick neighbour's basin floods less of it (merge and join rejoin them)
peak_window: 5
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
# ... but never two regions one of which is more than this many times as deep as the other (a thin
# wall lying on a thick grain through a contact too bright to open); null: no such guard
merge_depth_ratio: 2.0
# ... nor across a cut whose mean distance value is below this share of its saddle: a cut through
# one grain is solid all across (mean 1/3 to 1/2 of the saddle), a contact fused at one spot too
# bright to open lies in the dimmed gap elsewhere (two shells face to face: 0.09-0.13); null: no test
# (experiments/segment/README.md, "Contacts fused at a spot")
merge_cut_fill: 0.15
# join each region that is a piece by the fragment check (more than fragment_share_max of its
# boundary against deep solid of other regions) to the neighbour holding most of that boundary,
# never to one more than join_depth_ratio times as thick or thin (a thin wall lying on a thick grain)
# (experiments/segment/README.md, "Joining the pieces of thin walls", "Shells: the defaults of 2026-12-17 night")
join_pieces: true
join_depth_ratio: 2.0
# for the join, a neighbour's solid is deep from min(fragment_depth, this × the neighbour's largest
# distance to void) voxels: a wall only a little thicker than 2 × fragment_depth has deep solid
# along its middle only, so its tiles' shares stay under fragment_share_max; null: fragment_depth
join_relative_depth: 0.6
fill_pores: true       # each grain keeps the voids it encloses; grains.csv reports its porosity
# fragment check: a grain with more than fragment_share_max of its boundary against solid at
# least fragment_depth voxels from void is a piece of a grain (counted; dropped if drop_fragments)
fragment_depth: 3.0
fragment_share_max: 0.05
drop_fragments: true
drop_border: true      # drop grains cut by the volume's faces, whole (after merging)
border_ratio: 0.6      # ... and regions joined to them by a cut this deep (a share of the thinner side)
min_voxels: ${data.min_voxels}
