# DEM export: `mbgen export export.format=stl run_dir=PATH` writes run_dir/export/<which>/<format>/.
# Formats (see mbgen.io.export): stl, obj (meshes), vtk, vtu (ParaView), metaball (control points and
# k per particle, ComFluSoM-style body frame), sdf (level-set grid per particle), clump (multi-sphere),
# liggghts (multisphere templates + particledistribution/discrete), yade (clump script),
# lsdem (LS-DEM grain property files), comflusom (C++ header calling DEM::AddMetaball).
# Every export folder also holds grains.csv (volume, mass, centre of mass, principal inertia,
# equivalent diameter per grain) and size_distribution.csv (mass fractions by equivalent diameter).
format: stl              # one format, or a list: [stl, metaball, clump]
which: clones            # clones (generate/clones.npz), parents (serialize/avatars.npz), or both
# body: every file in the grain's body frame (origin at its centre of mass, axes along its principal
# axes of inertia, ascending moments); scan: meshes, level sets and clump lists put back where the
# grain sat in the scan (DEM templates stay in the body frame; grains.csv says where each grain sat)
frame: body
units: m                 # length unit of the files: m, cm, mm, um, nm, or the avatar set's own unit
density: 2650.0          # kg/m³ (quartz), for the masses and inertias of grains.csv and the DEM templates
resolution: 64           # marching-cubes cells along each grain's longest side (>= 8)
overwrite: false         # an existing export folder is refused unless true
size_bins: 10            # equivalent-diameter bins of size_distribution.csv (geometric spacing)
select:                  # a subset; all null: every avatar. Applied in this order:
  first: null            # the first N avatars
  indices: null          # a list of avatar indices, e.g. [0, 4, 7]
  feature: null          # a shape feature (V, A, Dn, Ds, Dns, CSF, phi, C, or an alias such as sphericity)
  range: null            # [low, high] of that feature, inclusive, lengths in `units`
sdf:
  cells: 48              # level-set grid cells along the longest side of the grain's bounding box
  padding: 3             # extra grid nodes beyond the box on every side
clump:
  cells: 40              # grid for candidate sphere centres (inside nodes), cells along the longest side
  check_cells: 80        # finer grid on which the solid and the sphere union are measured (true union, not summed)
  max_volume_error: 0.03 # |union volume / solid volume - 1| a clump must meet
  max_inertia_error: 0.05 # largest |union principal moment / solid's - 1| a clump must meet
  # the two bounds above are met with a handful of spheres on sand-like grains (default data: median
  # 4.5, IoU with the solid about 0.82); a shape bound asks for more (IoU 0.9+: tens to hundreds)
  min_iou: 0.0           # least intersection-over-union of the union with the solid (0: no shape bound)
  max_spheres: 400       # sphere cap: a grain that still misses a bound is written, warned about and flagged
liggghts:
  atom_type: 1           # atom type of every sphere of the templates
  ntry: 1000000          # Monte-Carlo tries LIGGGHTS uses for each template (the doc warns below 1e5)
yade:
  discretization: 30     # appendClumped grid for the union's mass centre; the exported mass and inertia are set after
lsdem:
  cells: 40              # level-set grid cells along the grain's longest side
  padding: 2             # extra grid nodes beyond the box on every side
  points: 1000           # surface nodes per grain (evenly sampled on the f = 1 mesh)
  kn: 30000.0            # contact stiffnesses and friction written into each grain file (LS-DEM reads them there)
  ks: 27000.0
  mu: 0.4
gallery:
  count: 8               # parents and clones shown side by side in gallery.png
  resolution: 32         # mesh resolution of the pictures
