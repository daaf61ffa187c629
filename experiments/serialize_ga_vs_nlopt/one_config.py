"""Fit chosen stones with one serializer config through `mbgen.fit_metaball`; print a Markdown table.

    MBGEN_DATA=/work/shared/data PYTHONPATH=../../src python one_config.py ga_paper 9,10 > paper_procedure.md
"""

import os
import sys
import time
from pathlib import Path

from mbgen import fit_metaball
from mbgen.io.grains import load_grains

config, names = sys.argv[1], sys.argv[2].split(",")
data = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
print(f"# serializer `{config}` on stones {','.join(names)} ({time.strftime('%Y-%m-%d %H:%M')})\n")
print("| stone | IoU | RMS(f−1) | F after GA | F final | GS fell back to GA | s (incl. compile on the first) |")
print("|---|---|---|---|---|---|---|")
folder = data / "stones-eesd20"
for g in [g for g in load_grains(folder, truth_meshes=folder / "meshes") if g.name in names]:
    m = fit_metaball(g.points, normals=g.normals, mesh=g.mesh, config=config).metrics
    print(f"| {g.name} | {m['iou']:.3f} | {m['rms']:.3f} | {m['F_ga']:.1f} | {m['F_gs']:.1f} | {bool(m['gs_fallback'])} | {m['seconds']:.1f} |")
