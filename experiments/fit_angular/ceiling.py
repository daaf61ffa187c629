"""How much area the stones lose when their edges are blurred: Taubin smoothing (10 iterations) of
the truth mesh, and marching cubes of its 64-voxel occupancy blurred by a Gaussian of 0.75 voxel.

    python ceiling.py RUN/segment/grains.npz
"""
import sys
import numpy as np, trimesh
from mbgen.io.grains import GrainSet
from mbgen.features import shape_features
from skimage import measure
gs=[g for g in GrainSet.load('sys.argv[1]').grains if g.mesh is not None]
for g in gs:
    m=g.mesh
    ft=shape_features(m)
    sm=m.copy(); trimesh.smoothing.filter_taubin(sm, iterations=10)
    fs=shape_features(sm)
    # voxel occupancy at 64 along longest side, MC
    from mbgen.serialize.metrics import mesh_occupancy
    lo,hi=m.bounds; h=(hi-lo).max()/63; shape=tuple(int(np.ceil((hi[i]-lo[i])/h))+3 for i in range(3))
    origin=lo-h*np.array([0.5/np.sqrt(2),0.5/np.sqrt(3),0.5])
    occ=mesh_occupancy(m,origin,h,shape)
    from scipy.ndimage import gaussian_filter
    v,f,_,_=measure.marching_cubes(gaussian_filter(occ.astype(float),0.75),0.5)
    mc=trimesh.Trimesh(v*h,f)
    print(g.name, len(m.faces), f"taubin10 A {100*(fs['A']/ft['A']-1):+.1f}% phi {100*(fs['phi']/ft['phi']-1):+.1f}%  vox64 A {100*(mc.area/ft['A']-1):+.1f}% ", flush=True)
