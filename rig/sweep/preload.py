"""Imported by a sweep's forkserver before it forks the workers: :func:`rig.sweep.warm.warm_up`."""

from __future__ import annotations

from rig.sweep.warm import warm_up

warm_up()
