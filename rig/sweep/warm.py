"""What a sweep's worker needs before its first run, done once per sweep, not once per worker.

The local pool's workers are forked from a ``forkserver`` process (:func:`pool_context`) that
runs :func:`warm_up` first (it imports :mod:`rig.sweep.preload`). That loads the whole run
path (the experiment runner, the mock backend, the telemetry writer with rerun and pyarrow,
and the modules a run imports only when it first needs them) and asks the manifest's two slow
facts, the git revision and the package versions (both cached per process), so that every
worker starts with them done.

With the ``spawn`` start method before, each worker paid all of that itself: about 1.4 s of CPU
time for the imports and 0.3-0.5 s more in its first run (2026-12-17, on the development VM),
which on a 2-core machine shared with other work is CPU time the runs did not get.

A forked worker has the forkserver's environment variables and imported code, as of the first
sweep of the process (its working folder and ``sys.path`` are the parent's, as with
``spawn``): a sweep's job carries everything a run needs (its profiles as read, its values
and seed), so nothing of the run depends on what changes later in the parent's environment.
"""

from __future__ import annotations

import multiprocessing
import signal
import threading
from multiprocessing.context import BaseContext

#: The modules the forkserver imports before it forks a worker (the last one calls
#: :func:`warm_up`). ``__main__``: the parent's main script (``rig``'s console script, a
#: benchmark), which every worker forked without it runs again before its first run (as
#: ``__mp_main__``: 0.05-0.1 s of CPU a worker for ``rig``'s, which imports ``rig.cli``); the
#: forkserver runs it once instead, and a ``python -m`` main is not run at all.
PRELOAD = ("__main__", "rig.sweep.worker", "rig.sweep.preload")


def warm_up() -> None:
    """Import the run path and fill the per-process caches of the manifest (idempotent)."""
    import numpy.random  # noqa: F401 - the mock's noise sources
    import pyarrow.compute  # noqa: F401 - the metrics' reading of the run's table

    import rig.experiments.runner  # noqa: F401 - the run path
    import rig.hal.mock_backend  # noqa: F401
    import rig.sweep.worker  # noqa: F401 - what the pool calls
    from rig.telemetry.run_folder import git_revision, package_versions

    git_revision()
    package_versions()


def pool_context() -> BaseContext:
    """The start method of a sweep's local pool: ``forkserver``, preloaded with this module.

    Falls back to ``spawn`` where there is no ``forkserver`` (not POSIX). A forkserver that
    another part of the process started before keeps its own preload (the workers then warm
    up in :func:`rig.sweep.worker.init_worker`, as with ``spawn``).
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def start_pool() -> None:
    """Start the local pool's forkserver now, so that its imports overlap the caller's work.

    The forkserver imports the run path before it forks the first worker (1.2-1.6 s of one
    core here, 2026-12-17); ``rig sweep`` calls this before it loads the profiles and
    validates the sweep's points (0.5 s, and 1.3 s more for 100 runs), so that the two share
    the machine's cores instead of following one another. Bad input then leaves a forkserver
    that finishes its imports and exits (it sees the command's end once they are done).
    Returns at once (the first fork waits for the imports); idempotent; nothing where the
    pool is not a forkserver's.

    The forkserver and multiprocessing's resource tracker are started with SIGHUP ignored (a
    disposition that survives ``exec``): the terminal's closing (SIGHUP to the whole foreground
    group) stops the sweep as SIGTERM does, and must not end them under the runs it waits for
    (the tracker ignores SIGINT and SIGTERM itself, not SIGHUP; a new one would print
    tracebacks about the resources it never saw).
    """
    ctx = pool_context()
    if ctx.get_start_method() != "forkserver":
        return
    from multiprocessing import forkserver, resource_tracker

    hup = getattr(signal, "SIGHUP", None)
    if hup is None or threading.current_thread() is not threading.main_thread():
        forkserver.ensure_running()
        return
    previous = signal.signal(hup, signal.SIG_IGN)
    try:
        resource_tracker.ensure_running()
        forkserver.ensure_running()
    finally:
        signal.signal(hup, previous)
