"""Reading scans, meshes and point clouds; writing exports for DEM codes and viewers."""
