"""Process pools that start under any launcher: a plain script, Hydra's basic launcher, or a job of
Hydra's joblib launcher (which runs each job in a loky worker process).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import Executor


def _pin_to_cores(counter, cores, then, workers: int = 0) -> None:
    """A spawned worker's first act: take the next share of `cores` (by `counter`) as the only cores
    it runs on, before it imports JAX (whose threads inherit the affinity), then `then()`. With
    `workers` <= len(cores) the shares are disjoint and together cover `cores` (16 cores, 2 workers:
    8 each, not 1); with more workers than cores, one core each, round robin."""
    with counter.get_lock():
        i = counter.value
        counter.value += 1
    if cores:
        w = int(workers) if 0 < int(workers) <= len(cores) else len(cores)
        j = i % w
        os.sched_setaffinity(0, set(cores[j * len(cores) // w : (j + 1) * len(cores) // w]))
    if then is not None:
        then()


def process_pool(workers: int, *, initializer=None, pin_cores: bool = False) -> Executor:
    """A pool of `workers` fresh (spawned) Python processes, usable as a context manager.

    JAX is not fork-safe, so workers are spawned, never forked. A spawned child restores its
    parent's multiprocessing start method before it unpickles any work; inside a loky worker that
    method is "loky", which a plain multiprocessing child does not know ("cannot find context for
    'loky'", then BrokenProcessPool). There the pool is loky's own, whose children import loky first;
    it has the same Executor interface.

    pin_cores: each worker runs on its own share of this process's affinity set (one core each when
    there are at least as many workers as cores, round robin; Linux only: elsewhere, and under loky,
    the workers are not pinned). For JAX work of small kernels: each
    process would otherwise run XLA's threads over every core, and `workers` such processes contend
    for them (measured on 2 cores, 16 Ottawa-like grains fitted per process in batches of 8, two
    rounds: one process 1.15 / 1.27 s per grain; two processes pinned to a core each 1.51-1.57 /
    1.42-1.45 s, 1.5-1.75x the throughput; two unpinned 1.93-1.99 / 1.86-2.00 s, 1.2-1.3x;
    experiments/serialize_ga_vs_nlopt section 2).
    """
    if mp.get_start_method(allow_none=True) == "loky":
        from joblib.externals.loky import ProcessPoolExecutor as LokyPool

        return LokyPool(max_workers=workers, initializer=initializer)
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")
    if pin_cores and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_pin_to_cores,
                                   initargs=(ctx.Value("i", 0), cores, initializer, workers))
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=initializer)


# JAX reads these when it is imported (spawned workers) and through jax.config (this process)
_CACHE_SETTINGS = {
    "jax_compilation_cache_dir": "",  # the folder
    # every compiled program is kept: most of a run's ~100 compiles take well under JAX's default
    # threshold of 1 s, and together they are tens of seconds (the prior check alone: ~16 s)
    "jax_persistent_cache_min_compile_time_secs": 0.0,
    "jax_persistent_cache_min_entry_size_bytes": -1,
    "jax_compilation_cache_max_size": 2**30,  # least recently used entries go beyond 1 GiB
}


def machine_key() -> str:
    """A name for this machine's kind: its architecture, the CPU's feature flags and the jaxlib
    version (XLA's compiled CPU code is for the features of the machine that compiled it, so a
    cluster's login and compute nodes sharing a home folder keep separate caches)."""
    import hashlib
    import platform

    flags = ""
    try:
        with open("/proc/cpuinfo") as fh:
            flags = next((line for line in fh if line.startswith(("flags", "Features"))), "")
    except OSError:
        pass
    try:
        from importlib.metadata import version

        jaxlib = version("jaxlib")
    except Exception:  # noqa: BLE001 - a missing distribution's metadata only changes the key
        jaxlib = "?"
    digest = hashlib.sha256(f"{platform.machine()}|{flags}|{jaxlib}".encode()).hexdigest()[:12]
    return f"{platform.machine()}-{digest}"


def compile_cache_environment(folder) -> dict[str, str]:
    """The environment variables that give JAX the persistent compilation cache in `folder` with
    this module's settings (JAX reads them when it is imported)."""
    return {key.upper(): str(value) for key, value in {**_CACHE_SETTINGS, "jax_compilation_cache_dir": str(folder)}.items()}


def use_compile_cache(folder) -> "os.PathLike | None":
    """Keep JAX's compiled programs in `folder`/`machine_key()` (JAX's persistent compilation cache),
    for this process and the processes it spawns from now on; None or "" leaves it off. A
    non-empty JAX_COMPILATION_CACHE_DIR in the environment names the folder instead, and settings
    of the cache already in the environment are kept. Returns the folder in use, or None (off, or
    the folder cannot be made or written: a warning, and the run compiles as without it).

    Call it before JAX compiles anything: JAX settles on its cache at the first compilation.
    A later run on the same machine (a sweep's later jobs, a rerun) loads the programs instead of
    compiling them; the programs, hence the results, are the same.
    """
    import logging
    import sys
    from pathlib import Path

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        where = Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    elif not folder:
        return None
    else:
        where = Path(os.path.expanduser(str(folder))) / machine_key()
    try:
        where.mkdir(parents=True, exist_ok=True)
        if not os.access(where, os.W_OK | os.X_OK):
            raise PermissionError("not writable")
    except OSError as exc:
        logging.getLogger(__name__).warning("compile cache %s cannot be made (%s); compiling without it", where, exc)
        return None
    env = compile_cache_environment(where)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = env.pop("JAX_COMPILATION_CACHE_DIR")
    for key, value in env.items():
        os.environ.setdefault(key, value)  # a setting the user made wins
    if "jax" in sys.modules:  # else JAX reads the environment when it is imported (and spares a run that never uses it the import)
        import jax

        for key, value in _CACHE_SETTINGS.items():
            jax.config.update(key, type(value)(os.environ[key.upper()]))
    return where
