# DEM export: `mbgen export export.format=stl run_dir=PATH` writes run_dir/export/<which>/<format>/.
# Formats (see mbgen.io.export): stl, obj (meshes), vtk, vtu (ParaView), metaball (control points and
# k per particle, ComFluSoM-style body frame), sdf (level-set grid per particle), clump (multi-sphere).
format: stl              # one format, or a list: [stl, metaball, clump]
which: clones            # clones (generate/clones.npz), parents (serialize/avatars.npz), or both
frame: centred           # lengths are always physical; scan: also put each grain back where it sat in the scan
resolution: 64           # marching-cubes cells along each grain's longest side (>= 8)
overwrite: false         # an existing export folder is refused unless true
sdf:
  cells: 48              # level-set grid cells along the longest side of the grain's bounding box
  padding: 3             # extra grid nodes beyond the box on every side
clump:
  cells: 40              # grid for sphere centres and volume measurement, cells along the longest side
  # inscribed spheres leave a thin shell under the surface unfilled, which fills slowly (random
  # 10-point blobs: -0.23 with 2 spheres, -0.15 with about 60), so the bound is not tight
  max_volume_error: 0.15 # stop adding spheres once |clump volume / solid volume - 1| is below this
  max_spheres: 300       # refuse a grain that needs more spheres than this to meet the bound
gallery:
  count: 8               # parents and clones shown side by side in gallery.png
  resolution: 32         # mesh resolution of the pictures
