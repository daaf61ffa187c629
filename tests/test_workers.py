"""mbgen.workers.process_pool: spawned workers, optionally one core each."""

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
def test_pinning_goes_round_robin_over_the_cores_and_then_runs_the_initializer():
    import multiprocessing as mp

    from mbgen.workers import _pin_to_core

    parent = os.sched_getaffinity(0)
    cores = sorted(parent)
    counter, calls = mp.get_context("spawn").Value("i", 0), []
    try:
        for i in range(len(cores) + 1):
            _pin_to_core(counter, cores, lambda: calls.append(1))
            assert os.sched_getaffinity(0) == {cores[i % len(cores)]}
    finally:
        os.sched_setaffinity(0, parent)
    assert counter.value == len(cores) + 1 and len(calls) == len(cores) + 1


def test_unpinned_workers_keep_the_parent_affinity():
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("no CPU affinity on this platform")
    with process_pool(1) as ex:
        assert ex.submit(os.sched_getaffinity, 0).result() == os.sched_getaffinity(0)


@pinnable
def test_pinned_workers_split_the_parent_set_when_there_are_more_cores_than_workers():
    import multiprocessing as mp

    from mbgen.workers import _pin_to_core

    parent = os.sched_getaffinity(0)
    cores = sorted(parent)
    counter, got = mp.get_context("spawn").Value("i", 0), []
    try:
        for _ in range(2):
            _pin_to_core(counter, cores, None, workers=2)
            got.append(os.sched_getaffinity(0))
    finally:
        os.sched_setaffinity(0, parent)
    assert got[0] | got[1] == parent and not got[0] & got[1] or len(cores) < 2
