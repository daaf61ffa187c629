"""Benchmarks run end to end at tiny sizes (their figures are not checked: they are not timed tests)."""

import json

import numpy as np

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


def test_division_bound_loop_does_the_sums_it_times():
    """The serialize bench's division bound is a real loop of the kernel's shapes: its sums are
    Σ_i Σ_j k_i / (h_j + s_i) for every individual, as NumPy gives them (no timing asserted)."""
    from mbgen.bench import _division_loop

    rng = np.random.default_rng(0)
    G, P, m, n = 2, 13, 50, 12  # P not a multiple of the chunk: padded as the kernel pads
    k, s = rng.uniform(0, 0.1, (G, P, n)), rng.uniform(1, 2, (G, P, n))
    h = rng.uniform(0, 1, (G, m))
    for op, pair in [("divide", np.divide), ("multiply", np.multiply)]:
        got = np.asarray(_division_loop(chunk=8, op=op)(*(np.float32(a) for a in (k, s, h))))  # (2, G, 8)
        want = np.sum(pair(k[..., None], h[:, None, None, :] + s[..., None]), axis=(-2, -1))  # (G, P)
        assert np.allclose(np.moveaxis(got, 0, 1).reshape(G, -1)[:, :P], want, rtol=1e-5)


def test_select_bench_meshes_the_pool_alike_in_both_ways(capsys, monkeypatch):
    """The selection pool's bench prints both figures, and the worker processes gave the baseline's
    descriptors (the pool is shared with a spawned worker from 32 avatars here; no timing asserted)."""
    import mbgen.generate
    from mbgen.bench import bench_select

    monkeypatch.setattr(mbgen.generate, "SELECT_SPAWN_MIN", 32)
    result = bench_select(count=48, workers=2, baseline_count=40)
    assert result["same"] is True and result["seconds"] > 0 and result["baseline_seconds"] > 0
    out = capsys.readouterr().out
    assert "ours: 2 processes" in out and "baseline: 1 process" in out
