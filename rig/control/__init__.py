"""Control core: CMG array model, singularity measures, allocation laws, moment references.

Pure numpy, no I/O: numpy in, numpy out. Equations are numbered as in the paper
(``/work/shared/paper/dsr-cmg-torque-control.md``); ``docs/control.md`` maps them to the code and
lists every open choice with its parameter and reason.

Typical use in a 500 Hz loop::

    from rig.control import TABLE_I_EXP, make_law, rig_geometry, make_reference, paper_ramp_exp

    law = make_law("dsr", TABLE_I_EXP, rig_geometry())
    state = law.new_state()            # fill state.gamma, .gamma_dot, .Omega, ... each tick
    ref = make_reference(paper_ramp_exp())
    M_ref = np.zeros(3)
    ...
    ref.evaluate(t, M_ref)
    state.t = t
    res = law.step(state, M_ref)       # res.gamma_dot_ref (velocity mode), res.u (torque mode)
"""

from rig.control.allocation import AllocationLaw
from rig.control.baselines import SdaLaw, SrLaw
from rig.control.errors import ControlInputError
from rig.control.geometry import CmgGeometry, backpack_geometry, rig_geometry
from rig.control.laws import LAW_NAMES, DsrLaw, SwLaw, SwWieLaw, make_law
from rig.control.measures import SingularityMeasures, singularity_measures
from rig.control.model import CmgArray, GimbalFrames
from rig.control.params import (
    TABLE_I_EXP,
    TABLE_I_SIM,
    TABLE_I_SIM_HUMAN,
    ControlParams,
    HumanParams,
    k_uns_tau_from_delta_gamma,
)
from rig.control.records import AllocationResult, CmgState
from rig.control.reference import (
    MomentReference,
    RampHold,
    RampHoldSpec,
    ReferenceSpec,
    Sine,
    SineSpec,
    Step,
    StepSpec,
    make_reference,
    paper_ramp_exp,
    paper_ramp_sim,
)

__all__ = [
    "LAW_NAMES",
    "TABLE_I_EXP",
    "TABLE_I_SIM",
    "TABLE_I_SIM_HUMAN",
    "AllocationLaw",
    "AllocationResult",
    "CmgArray",
    "CmgGeometry",
    "CmgState",
    "ControlInputError",
    "ControlParams",
    "DsrLaw",
    "GimbalFrames",
    "HumanParams",
    "MomentReference",
    "RampHold",
    "RampHoldSpec",
    "ReferenceSpec",
    "SdaLaw",
    "Sine",
    "SineSpec",
    "SingularityMeasures",
    "SrLaw",
    "Step",
    "StepSpec",
    "SwLaw",
    "SwWieLaw",
    "backpack_geometry",
    "k_uns_tau_from_delta_gamma",
    "make_law",
    "make_reference",
    "paper_ramp_exp",
    "paper_ramp_sim",
    "rig_geometry",
    "singularity_measures",
]
