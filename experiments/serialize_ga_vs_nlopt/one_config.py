"""Fit chosen stones with one serializer config through `mbgen.fit_metaball`; print a Markdown table.

    MBGEN_DATA=/work/shared/data PYTHONPATH=../../src python one_config.py ga_paper 9,10 > paper_procedure.md
"""

import os
import sys
import time
from pathlib import Path

from mbgen import fit_metaball
from mbgen.serialize.clouds import eesd_stones

config, names = sys.argv[1], sys.argv[2].split(",")
data = Path(os.environ.get("MBGEN_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
print(f"# serializer `{config}` on stones {','.join(names)} ({time.strftime('%Y-%m-%d %H:%M')})\n")
print("| stone | IoU | RMS(f−1) | F after GA | F final | GS fell back to GA | s (incl. compile on the first) |")
print("|---|---|---|---|---|---|---|")
for name, pts, nrm, mesh in eesd_stones(data / "stones-eesd20", names=names):
    m = fit_metaball(pts, normals=nrm, mesh=mesh, config=config).metrics
    print(f"| {name} | {m['iou']:.3f} | {m['rms']:.3f} | {m['F_ga']:.1f} | {m['F_gs']:.1f} | {bool(m['gs_fallback'])} | {m['seconds']:.1f} |")
