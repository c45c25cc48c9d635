"""Exceptions raised by every driver, from one root :class:`DriverError`.

Library exceptions (``can.CanError``, ``serial.SerialException``, ``OSError``) are translated
into these at the boundary with ``raise ... from err`` so that callers handle one hierarchy.
"""

from __future__ import annotations


class DriverError(Exception):
    """Root of every error raised by :mod:`drivers`."""


class DeviceTimeoutError(DriverError, TimeoutError):
    """A device did not answer within the explicit timeout."""


class ProtocolError(DriverError, ValueError):
    """Bytes on the wire that do not follow the protocol.

    Attributes:
        data: The offending bytes, shown in the message as hex.
    """

    def __init__(self, message: str, data: bytes = b"") -> None:
        self.data = bytes(data)
        shown = f" (bytes: {self.data.hex(' ')})" if self.data else ""
        super().__init__(f"{message}{shown}")


class DeviceFaultError(DriverError):
    """A device reported a fault code.

    Attributes:
        device: Which device (e.g. ``"odrive node 0"``).
        code: The raw fault code.
        name: The fault's name from the device documentation.
    """

    def __init__(self, device: str, code: int, name: str, detail: str = "") -> None:
        self.device = device
        self.code = code
        self.name = name
        extra = f": {detail}" if detail else ""
        super().__init__(f"{device} reports fault {name} (0x{code:x}){extra}")


class LinkLostError(DriverError, ConnectionError):
    """The bus or port is gone (unplugged adapter, bus-off, closed pty)."""
