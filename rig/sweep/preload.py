"""Imported by a sweep's forkserver (only there) before it forks the workers.

It runs :func:`rig.sweep.warm.warm_up`, and makes the forkserver ignore SIGTERM and SIGHUP as it
ignores SIGINT already (CPython sets that after the preload): a signal to the sweep's whole
process group (a batch scheduler ending the job, the terminal closing) must not take the
forkserver down, for the pool's workers report their ends through it, and the pool would count
every run under way as lost.
"""

from __future__ import annotations

import signal

from rig.sweep.warm import warm_up

for _name in ("SIGTERM", "SIGHUP"):
    if hasattr(signal, _name):
        signal.signal(getattr(signal, _name), signal.SIG_IGN)
warm_up()
