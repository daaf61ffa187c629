"""Process pools that start under any launcher: a plain script, Hydra's basic launcher, or a job of
Hydra's joblib launcher (which runs each job in a loky worker process).
"""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import Executor


def process_pool(workers: int, *, initializer=None) -> Executor:
    """A pool of `workers` fresh (spawned) Python processes, usable as a context manager.

    JAX is not fork-safe, so workers are spawned, never forked. A spawned child restores its
    parent's multiprocessing start method before it unpickles any work; inside a loky worker that
    method is "loky", which a plain multiprocessing child does not know ("cannot find context for
    'loky'", then BrokenProcessPool). There the pool is loky's own, whose children import loky first;
    it has the same Executor interface.
    """
    if mp.get_start_method(allow_none=True) == "loky":
        from joblib.externals.loky import ProcessPoolExecutor as LokyPool

        return LokyPool(max_workers=workers, initializer=initializer)
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=initializer)
