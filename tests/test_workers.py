"""mbgen.workers.process_pool: spawned workers, optionally each on its own share of the cores."""

import os

import pytest

from mbgen.workers import process_pool

pinnable = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this platform")


@pinnable
def test_pinned_workers_each_run_on_one_core_of_the_parent_set():
    parent = os.sched_getaffinity(0)
    with process_pool(2, pin_cores=True) as ex:
        seen = [ex.submit(os.sched_getaffinity, 0).result() for _ in range(6)]
    # 2 workers: each its own half of the parent's cores (one core each on 2 cores)
    assert all(0 < len(s) <= -(-len(parent) // 2) and s <= parent for s in seen)
    assert os.sched_getaffinity(0) == parent  # the parent itself is left as it was


@pinnable
@pytest.mark.parametrize("workers", [0, 2])
def test_pinning_shares_the_cores_and_then_runs_the_initializer(workers):
    # workers 0 (unknown) or more than the cores: one core each, round robin; workers <= cores:
    # disjoint shares that together cover the parent's set
    import multiprocessing as mp

    from mbgen.workers import _pin_to_cores

    parent = os.sched_getaffinity(0)
    cores = sorted(parent)
    counter, calls, got = mp.get_context("spawn").Value("i", 0), [], []
    rounds = len(cores) + 1 if workers == 0 else workers
    try:
        for _ in range(rounds):
            _pin_to_cores(counter, cores, lambda: calls.append(1), workers=workers)
            got.append(os.sched_getaffinity(0))
    finally:
        os.sched_setaffinity(0, parent)
    assert counter.value == rounds and len(calls) == rounds
    if workers == 0:
        assert got == [{cores[i % len(cores)]} for i in range(rounds)]
    else:
        assert got[0] | got[1] == parent and not got[0] & got[1] or len(cores) < 2


def test_unpinned_workers_keep_the_parent_affinity():
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("no CPU affinity on this platform")
    with process_pool(1) as ex:
        assert ex.submit(os.sched_getaffinity, 0).result() == os.sched_getaffinity(0)



_CACHED_RUN = """
import sys
import jax, jax.numpy as jnp
from mbgen.workers import use_compile_cache
where = use_compile_cache(sys.argv[1])
print(where)
print(float(jax.jit(lambda x: jnp.sin(x) @ x.T)(jnp.arange(12.0).reshape(3, 4)).sum()))
"""


def test_compile_cache_keeps_programs_per_machine_and_gives_the_same_results(tmp_path):
    """use_compile_cache: programs go to folder/machine_key() and a second process (another run on
    this machine) reads them and computes the same; an environment's JAX_COMPILATION_CACHE_DIR wins."""
    import subprocess
    import sys

    from mbgen.workers import machine_key

    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    run = lambda folder, **extra: subprocess.run([sys.executable, "-c", _CACHED_RUN, str(folder)], env={**env, **extra},
                                                 capture_output=True, text=True, check=True).stdout.split()
    first = run(tmp_path / "cache")
    assert first[0] == str(tmp_path / "cache" / machine_key())
    entries = sorted(p.name for p in (tmp_path / "cache" / machine_key()).iterdir())
    assert entries
    again = run(tmp_path / "cache")
    assert again == first and sorted(p.name for p in (tmp_path / "cache" / machine_key()).iterdir()) == entries
    mine = tmp_path / "mine"
    assert run(tmp_path / "cache", JAX_COMPILATION_CACHE_DIR=str(mine))[0] == str(mine) and any(mine.iterdir())


def test_compile_cache_off_or_unwritable_compiles_without_it(tmp_path, monkeypatch, caplog):
    from mbgen.workers import use_compile_cache

    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    assert use_compile_cache(None) is None and use_compile_cache("") is None
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    assert use_compile_cache(blocked) is None
    assert "cannot be made" in caplog.text and "JAX_COMPILATION_CACHE_DIR" not in os.environ
