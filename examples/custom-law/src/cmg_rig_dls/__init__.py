"""An example plugin law for cmg-rig: the plain damped least-squares inverse (``dls``).

Installed, it is found by its entry point in the group ``cmg_rig.laws``
(``rig run experiment pi --controller dls``); not installed, by ``--controller
cmg_rig_dls:DlsLaw`` with its ``src`` folder on ``PYTHONPATH``.
"""

from cmg_rig_dls.law import DlsLaw, DlsParams

__all__ = ["DlsLaw", "DlsParams"]
