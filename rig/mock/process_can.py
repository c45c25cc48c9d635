"""CAN between two processes: python-can's ``udp_multicast`` interface, kept on loopback.

The devices of a ``[backend] devices = "process"`` run (:mod:`rig.mock.process`) live in a child
process; the ODrive driver of the control process and the simulator reach each other through a
:class:`LoopbackCanBus` each, a :class:`can.interfaces.udp_multicast.UdpMulticastBus` (python-can's
inter-process interface: every frame a msgpack datagram to a multicast group) with four changes:

* **Loopback only.** python-can joins the group on the default interface (``INADDR_ANY``) and
  sends out of it, so on a machine with a network the frames leave the host (TTL 1: onto the
  LAN). Here the socket sends out of 127.0.0.1 (``IP_MULTICAST_IF``) and joins the group there;
  ``IP_MULTICAST_ALL = 0`` keeps it to the groups it joined itself (by default Linux hands a
  socket bound to a port every multicast datagram for that port, of any group anybody joined).
* **One group per direction.** A udp_multicast bus receives what it sends itself (the kernel
  loops multicast back to every member on the host, the sender included; python-can cannot turn
  that off: ``receive_own_messages=True`` is refused, ``False`` is not honoured). So each end
  joins the group it receives on and sends to the other end's group: the host's frames go to
  the device group, the device's to the host group, and neither end sees its own.
* **The sender's timestamp is kept.** python-can replaces a received frame's timestamp by the
  kernel's receive time (wall-clock epoch); the mock's timed links stamp every frame with the
  time the simulator sent it on the run's clock (both processes share it), and the driver's
  ``frame_timestamps`` count the ages from that (:mod:`rig.mock.timing`).
* **A poll does not wait.** ``recv(timeout=0)`` (the driver's poll, every tick) is one
  non-blocking ``recv`` of the socket, without python-can's ``select`` first (nor, when no
  filters are set, its ``recv`` loop); with a timeout, ``select`` as python-can does.

Per run the parent picks a fresh port and two fresh groups in 239.255.0.0/16 (the IPv4
organisation-local scope, RFC 2365): two runs on one machine do not hear each other.

What this relies on in python-can (4.4-4.6.1, the range ``pyproject.toml`` pins): the bus's
``fileno()`` is its socket, bound to ``("", port)`` and a member of ``channel`` on
``INADDR_ANY`` (changed here with ``setsockopt`` on a duplicate of that descriptor), and
``can.interfaces.udp_multicast.utils.pack_message`` / ``unpack_message`` are its wire format.
A ``can.Bus(interface="udp_multicast", channel=GROUP, port=PORT)`` on the same machine hears
the frames of ``GROUP`` (a stock bus keeps ``IP_MULTICAST_ALL`` on): ``python -m can.logger -i
udp_multicast -c GROUP --port PORT`` shows the traffic of a run.
"""

from __future__ import annotations

import os
import secrets
import select
import socket
import struct
from typing import Any

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

#: Linux's ``IP_MULTICAST_ALL`` (``socket`` does not export it before Python 3.12).
_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)
_LOOPBACK = socket.inet_aton("127.0.0.1")
#: Receive buffer of each end: a control process stalled for 100 ms leaves some 300 of the
#: drive's frames waiting (the default buffer of ~200 kB holds about as many datagrams).
_RCVBUF = 1 << 20


def link_addresses() -> tuple[str, str, int]:
    """A fresh (host group, device group, port) for one run's CAN link.

    The port is one the kernel hands out for UDP now (bound to port 0, then released), the
    groups two neighbours drawn at random in 239.255.0.0/16.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    n = secrets.randbelow(0x7FFF) * 2 + 2  # even, 2 ... 65534
    host = f"239.255.{n >> 8}.{n & 0xFF}"
    device = f"239.255.{(n + 1) >> 8}.{(n + 1) & 0xFF}"
    return host, device, port


class LoopbackCanBus(UdpMulticastBus):
    """One end of a run's CAN link: receives on ``rx_group``, sends to ``tx_group`` (loopback).

    See the module docstring for what differs from ``can.Bus(interface="udp_multicast")``.

    Args:
        rx_group: The multicast group this end receives on (it joins it on 127.0.0.1).
        tx_group: The group the other end receives on.
        port: The link's UDP port (both ends).
        **kwargs: Passed to :class:`~can.interfaces.udp_multicast.UdpMulticastBus`
            (``can_filters`` ...).

    Raises:
        can.CanInitializationError: The socket cannot be made or configured.
    """

    def __init__(self, rx_group: str, tx_group: str, port: int, **kwargs: Any) -> None:
        super().__init__(channel=rx_group, port=port, hop_limit=1, fd=False, **kwargs)
        try:
            sock = socket.socket(fileno=os.dup(self.fileno()))
        except OSError as err:
            super().shutdown()
            raise can.CanInitializationError(f"udp_multicast {rx_group}: {err}") from err
        try:
            group = socket.inet_aton(rx_group)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, _LOOPBACK)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_DROP_MEMBERSHIP,
                            group + struct.pack("@I", socket.INADDR_ANY))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, group + _LOOPBACK)
            sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF)
            sock.setblocking(False)
        except OSError as err:
            sock.close()
            super().shutdown()
            raise can.CanInitializationError(
                f"udp_multicast {rx_group}: cannot keep it on loopback ({err})") from err
        self._sock = sock
        self._dest = (tx_group, port)
        self.channel_info = f"udp_multicast rx {rx_group} tx {tx_group} port {port} (loopback)"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to the other end (one datagram; never waits).

        Raises:
            can.CanOperationError: The socket's send buffer is full, or it failed.
        """
        del timeout
        try:
            self._sock.sendto(pack_message(msg), self._dest)
        except BlockingIOError as err:
            raise can.CanOperationError("udp_multicast: send buffer full") from err
        except OSError as err:
            raise can.CanOperationError(f"udp_multicast: send failed ({err})") from err

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """As :meth:`can.BusABC.recv`; a poll (``timeout=0``) without filters takes a shortcut.

        The driver polls every tick until nothing is left: each frame and the last, empty, look
        went through python-can's loop of clock reads, filter test and debug logging (about a
        microsecond each here), which a poll with no filter to apply and no time to wait does not
        need. With filters, or a timeout, python-can's own ``recv``.

        Raises:
            can.CanOperationError: The socket failed, or a datagram is not a frame.
        """
        if timeout == 0 and self._filters is None:
            return self._recv_internal(0.0)[0]
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        sock = self._sock
        try:
            data = sock.recv(4096)
        except BlockingIOError:
            if timeout == 0:
                return None, False
            try:
                ready, _, _ = select.select([sock], [], [], timeout)
            except (OSError, ValueError) as err:
                raise can.CanOperationError(f"udp_multicast: wait failed ({err})") from err
            if not ready:
                return None, False
            try:
                data = sock.recv(4096)
            except BlockingIOError:
                return None, False
        except OSError as err:
            raise can.CanOperationError(f"udp_multicast: receive failed ({err})") from err
        try:
            msg = unpack_message(data, check=True)  # the sender's timestamp, kept
        except Exception as err:  # noqa: BLE001 - python-can does the same
            raise can.CanOperationError("udp_multicast: could not unpack a frame") from err
        msg.is_rx = True
        msg.channel = self.channel_info
        return msg, False

    def shutdown(self) -> None:
        """Close both descriptors of the socket (idempotent; never raises)."""
        try:
            self._sock.close()
        except OSError:
            pass
        super().shutdown()
