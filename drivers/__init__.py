"""Device drivers for the CMG rig: one module per protocol.

Each module has a pure codec (``encode_*`` / ``decode_*``, no I/O) and a thin device class over a
python-can ``Bus`` or a pyserial ``Serial``. This package never imports :mod:`rig`.
"""

from drivers.errors import (
    DeviceFaultError,
    DeviceTimeoutError,
    DriverError,
    LinkLostError,
    ProtocolError,
)

__all__ = [
    "DeviceFaultError",
    "DeviceTimeoutError",
    "DriverError",
    "LinkLostError",
    "ProtocolError",
]
