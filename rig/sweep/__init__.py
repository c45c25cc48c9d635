"""``rig sweep``: many lockstep runs over a grid (or random samples) of profile values.

* :mod:`rig.sweep.spec`: the command line's (or a sweep profile's) ``--set`` axes, the plan of
  runs and its validation against the profiles' own models, before any run starts;
* :mod:`rig.sweep.worker`: one run of the plan, in a worker process (a mock run of an
  experiment profile, or the N = 2 backpack simulation);
* :mod:`rig.sweep.execute`: the runs on a process pool (or a Dask cluster), the sweep folder,
  ``sweep.parquet``, resuming after Ctrl-C, the progress bar.

The figures of a sweep folder (``rig report SWEEP``) are drawn by
:mod:`rig.telemetry.sweep_report`.
"""
