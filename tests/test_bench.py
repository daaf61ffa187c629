"""Benchmarks run end to end at tiny sizes (their figures are not checked: they are not timed tests)."""

import json

import pytest

from mbgen.bench import bench_device


# slow: two fresh processes import JAX and compile the default serializer and the VAE step
# (8.5 min on the shared 2 cores at load 11; 1.5 min of CPU)
@pytest.mark.slow
def test_device_bench_on_cpu_writes_every_figure(tmp_path, monkeypatch):
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    out = tmp_path / "device.json"
    bench_device(grains=1, steps=20, avatars=20, out=str(out))
    rec = json.loads(out.read_text())
    assert rec["device"].startswith("cpu")
    rows = {r["what"]: r for r in rec["rows"]}
    assert set(rows) == {"serialize", "train", "features"}
    assert all(r["platform"] == "cpu" and r["seconds"] > 0 for r in rows.values())
    assert rows["train"]["steps"] == 20 and 0.0 < rows["serialize"]["median_iou"] <= 1.0
