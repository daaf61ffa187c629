"""Reading scans, meshes and point clouds; writing exports."""
