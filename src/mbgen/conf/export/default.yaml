format: stl
resolution: 64
overwrite: false
