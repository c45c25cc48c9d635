"""Bringing up a rig: procedures (jog, spin, encoder calibration) and what ``rig check`` says.

:mod:`rig.bringup.procedure` is the machinery every procedure runs on (a short run through the
experiments' session, with a run folder and the usual safe stop); the other modules are the
procedures of ``rig jog``, ``rig spin`` and ``rig calibrate encoder``.
"""
