"""System identification: ``rig identify gimbal|rotor`` (issue 18, section 4).

:mod:`~rig.identify.excitation` (the chirp and its budget), :mod:`~rig.identify.procedures`
(the runs, on :mod:`rig.bringup.procedure`), :mod:`~rig.identify.fit` (least squares with
standard errors), :mod:`~rig.identify.predict` (the models' response, for ``rig report``),
:mod:`~rig.identify.run` (the command's steps). Nothing is imported here: the report imports
the pure modules without the run's.
"""
