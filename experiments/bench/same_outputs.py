"""Do two evaluate stages give the same outputs? `python same_outputs.py RUN_A RUN_B`

Compares every file under RUN_A/evaluate and RUN_B/evaluate byte for byte (the feature tables,
their chunks in parts/, comparison.csv/.md, novelty.json and novelty_*.csv, the PNG figures) and
the metrics of DONE.json (its timestamps and seconds differ). PDFs carry their creation date, so
they differ between any two runs; they are listed apart.
"""
import hashlib
import json
import pathlib
import sys

a, b = (pathlib.Path(p) / "evaluate" for p in sys.argv[1:3])
fa = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
fb = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
if fa != fb:
    sys.exit(f"different files: {sorted(set(fa) ^ set(fb))}")
digest = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()
same, differ, pdf = [], [], []
for p in fa:
    if p.name == "DONE.json":
        ok = json.loads((a / p).read_text())["metrics"] == json.loads((b / p).read_text())["metrics"]
        (same if ok else differ).append(f"{p} (metrics)")
    elif p.suffix == ".pdf":
        pdf.append(str(p))
    else:
        (same if digest(a / p) == digest(b / p) else differ).append(str(p))
print(f"identical: {len(same)} files; differ: {differ or 'none'}; not compared (pdf): {len(pdf)}")
sys.exit(1 if differ else 0)
