"""The cloud's area estimated on the occupancy pool (`pool_area_weights`, tangent-plane distance)
against the truth mesh's area, for three delta widths.

    python areacheck.py RUN/segment/grains.npz
"""
import sys
import numpy as np
from mbgen.io.grains import GrainSet
from mbgen.serialize.fit import serializer_config, hull_from_config
from mbgen.serialize.occupancy import occupancy_labels, pool_area_weights
cfg=serializer_config("default")
gs=[g for g in GrainSet.load('sys.argv[1]').grains if g.mesh is not None]
for g in gs:
    h=hull_from_config(g.points,cfg,normals=g.normals,name=g.name)
    q,y,sd=occupancy_labels(h,samples=32000,band=0.15,far_fraction=0.2,neighbours=8,rng=0,return_distance=True)
    out=[]
    for w in (0.01,0.02,0.04):
        a,A=pool_area_weights(h,q,sd,band=0.15,far_fraction=0.2,width=w)
        out.append(f"w{w}: {100*(A*h.scale**2/g.mesh.area-1):+.1f}%")
    print(g.name, " ".join(out), flush=True)
