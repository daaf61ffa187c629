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

