"""The layers of the house: library code knows nothing of Hydra/omegaconf, nor of the stages."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "mbgen"
# the app layer: the CLI, the config schema, the stages, the run-folder/tracking machinery (with
# the sweep summary, a Hydra callback), benchmarks
APP = {"cli.py", "config.py", "pipeline.py", "tracking.py", "sweep_summary.py", "bench.py"}
IMPORT = re.compile(r"^\s*(from|import)\s+(omegaconf|hydra)\b", re.M)
STAGE_IMPORT = re.compile(r"^\s*(from\s+mbgen\.stages|import\s+mbgen\.stages|from\s+mbgen\s+import\s+stages)\b", re.M)


def _library_modules() -> list[Path]:
    return sorted(p for p in SRC.rglob("*.py")
                  if p.relative_to(SRC).parts[0] != "stages" and str(p.relative_to(SRC)) not in APP)


def test_library_sources_do_not_import_hydra_or_omegaconf():
    bad = [str(p.relative_to(SRC)) for p in _library_modules() if IMPORT.search(p.read_text())]
    assert not bad, f"library modules importing hydra/omegaconf: {bad}"


def test_library_sources_do_not_import_stages():
    bad = [str(p.relative_to(SRC)) for p in _library_modules() if STAGE_IMPORT.search(p.read_text())]
    assert not bad, f"library modules importing a stage module: {bad}"


def test_importing_every_library_module_loads_neither_hydra_nor_omegaconf():
    names = []
    for p in _library_modules():
        rel = p.relative_to(SRC).with_suffix("")
        parts = [x for x in rel.parts if x != "__init__"]
        names.append(".".join(["mbgen", *parts]))
    code = ("import importlib, sys\n"
            f"for n in {names!r}:\n    importlib.import_module(n)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('omegaconf', 'hydra')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
