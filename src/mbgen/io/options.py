"""The values the grain readers (`mbgen.io.grains`) accept for their options, importable without
the readers' dependencies: the config checks (`mbgen.config`) read them before any stage runs,
and importing trimesh for three constants cost the `mbgen` command ~1.5 s on every call.
"""

# metres per length unit; None for "voxel", the unit of a scan whose voxel size is unknown
LENGTH_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "nm": 1e-9, "voxel": None}
# a grain file that cannot be read: stop ("fail") or leave it out and go on ("skip")
ON_ERROR = ("fail", "skip")
# "largest_component": a mesh's largest closed piece (and the cavities inside it) is kept, other pieces dropped
REPAIRS = ("none", "largest_component")
