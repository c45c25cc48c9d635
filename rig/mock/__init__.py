"""The mock backend: a physics plant of the CMG on a pendulum and byte-exact device simulators.

* :mod:`rig.mock.dynamics` — the plant's equations ``(t, x, u, params) -> ẋ`` and electrics.
* :mod:`rig.mock.plant` — :class:`Plant`, their RK4 integrator, and its :class:`Truth`.
* :mod:`rig.mock.supply` — the bench supply with dynamics (off by default).
* :mod:`rig.mock.odrive_sim` — an ODrive on python-can's ``virtual`` bus (CAN Simple).
* :mod:`rig.mock.virtual_can` — the simulator's and the drivers' ends of that bus.
* :mod:`rig.mock.vesc_sim` — a VESC on a pty or a socket pair (VESC UART).
* :mod:`rig.mock.amt21_sim` — AMT21 encoders on a pty or a socket pair (RS-485).
* :mod:`rig.mock.serial_sim` — the serial links and the drivers' counting ports.
* :mod:`rig.mock.faults` — fault injection (``kind@at[+duration][*count][:value]``).
* :mod:`rig.mock.rig` — :class:`MockRig`, which owns and advances all of them.

The real drivers of :mod:`drivers` talk to the simulators; only the wire and the hardware are
replaced. The parameter models (:class:`MockRigParams` and all it nests) are in
:mod:`rig.config.mock`; they are re-exported here.
"""

from rig.config.faults import FAULT_KINDS, FaultSpec, parse_fault, parse_faults
from rig.config.mock import (
    Amt21EncoderParams,
    Amt21SimParams,
    CyclicRates,
    MockRigParams,
    OdriveSimParams,
    PlantParams,
    VescSimParams,
)
from rig.mock.faults import FaultSchedule
from rig.mock.plant import Plant, Truth
from rig.mock.rig import MockRig
from rig.mock.serial_sim import CountingSerial, SettleTimeoutError

__all__ = [
    "FAULT_KINDS",
    "Amt21EncoderParams",
    "Amt21SimParams",
    "CountingSerial",
    "CyclicRates",
    "FaultSchedule",
    "FaultSpec",
    "MockRig",
    "MockRigParams",
    "OdriveSimParams",
    "Plant",
    "PlantParams",
    "SettleTimeoutError",
    "Truth",
    "VescSimParams",
    "parse_fault",
    "parse_faults",
]
