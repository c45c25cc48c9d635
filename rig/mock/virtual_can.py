"""The mock's two ends of python-can's ``virtual`` bus: the simulator's and the drivers'.

Both are :class:`can.interfaces.virtual.VirtualBus` subclasses on the mock rig's channel, so a
plain ``can.Bus(interface="virtual")`` on that channel (a test's, a traffic logger's) sees and
reaches everything, as on a real bus.

* :class:`SimBus` (the ODrive simulator's end) delivers synchronously: its receive queue's
  ``put()`` calls the simulator's handler at once, on the sender's thread. A driver's ``send()``
  therefore returns only after the simulator has handled the frame, and an RTR reply is already
  in the driver's receive queue: no thread, no race, deterministic in lockstep.
* :class:`DriverBus` (``MockRig.open_can_bus()``) behaves as ``VirtualBus`` does, frame for
  frame, at a fraction of its cost on the 500 Hz path (see the class).

**What this relies on in python-can.** Each bus puts a queue of its own class in place of its
*own* receive queue, in the channel's list; it touches neither python-can's module state (its
dict of channels, its lock) nor any other bus's queue. That works because of how ``VirtualBus``
is built, which is not public API:

1. ``VirtualBus.__init__`` makes ``self.queue``, a plain :class:`queue.Queue`, and appends that
   same object to ``self.channel``, the channel's list of receive queues;
2. ``VirtualBus.send`` calls ``put(msg, block=True, timeout=timeout)`` on every queue of
   ``self.channel``, and ``VirtualBus._recv_internal`` calls
   ``self.queue.get(block=True, timeout=timeout)``;
3. ``_check_if_open()``, ``channel_id``, ``preserve_timestamps`` and ``receive_own_messages``
   are as in python-can's own ``send``.

This is so, unchanged, in every python-can from 4.1 to 4.6.1 (and in its development branch
after 4.6.1). :func:`_replace_queue` is the one place that uses (1); ``pyproject.toml`` pins
python-can to the range the mock is tested against, and ``tests/mock/test_mock_transport.py``
holds both buses to ``VirtualBus`` frame by frame.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

Handler = Callable[[can.Message], None]

def _replace_queue(bus: VirtualBus, new: queue.Queue[can.Message]) -> None:
    """Put ``new`` in place of ``bus``'s own receive queue, in the channel's list of queues too.

    The one place where the mock depends on how python-can's virtual bus is built (point 1 of
    the module doc). It needs no lock: ``new`` is appended, then the old queue removed, each
    one atomic list operation that no other bus's joining or leaving can split (nothing here
    depends on an index). The list is never without this bus (so a last other bus leaving
    meanwhile cannot drop the channel), and a frame sent between the two steps reaches ``new``
    (its copy in the old queue is dropped with it). A frame sent while the bus is still being
    built may miss it, as it may miss any bus that is not built yet. The queue is a properly
    built instance of its class: its attribute look-ups stay as fast as a plain queue's
    (changing an existing queue's class in place costs about half a microsecond a put here).

    Args:
        bus: A bus that has just joined its channel.
        new: Its new receive queue.

    Raises:
        TypeError: The bus's queue is not a plain :class:`queue.Queue` in its channel's list: a
            python-can outside the range the mock is tested against.
    """
    old = bus.queue
    if type(old) is not queue.Queue or not any(q is old for q in bus.channel):
        raise TypeError(
            f"virtual CAN channel {bus.channel_id!r}: python-can {can.__version__}'s VirtualBus "
            f"no longer keeps a plain queue.Queue in its channel's list "
            f"(got {type(old).__name__}); "
            "rig.mock.virtual_can is tested against the python-can range pinned in pyproject.toml"
        )
    bus.channel.append(new)
    bus.queue = new
    bus.channel.remove(old)  # by identity: a queue equals only itself


class _DirectQueue(queue.Queue[can.Message]):
    """A receive queue whose ``put()`` runs the handler immediately (see :class:`SimBus`)."""

    def __init__(self, handler: Handler) -> None:
        super().__init__()
        self._handler = handler

    def put(self, item: can.Message, block: bool = True, timeout: float | None = None) -> None:
        """Hand the frame to the simulator, on the sender's thread."""
        del block, timeout
        self._handler(item)

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message:
        """Never used: the simulator does not receive through a queue."""
        raise queue.Empty


class SimBus(VirtualBus):
    """A virtual bus whose incoming frames go straight to ``handler`` (see the module doc).

    Outgoing frames keep their timestamp (the simulator stamps them with rig time) and are
    copied field by field rather than deep-copied (several times faster).

    Args:
        channel: The virtual channel (unique per rig).
        handler: Called with every frame another bus on the channel sends.
    """

    def __init__(self, channel: str, handler: Handler) -> None:
        super().__init__(channel=channel, receive_own_messages=False, preserve_timestamps=True)
        _replace_queue(self, _DirectQueue(handler))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        del timeout
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus on the channel.

        The first receiver gets ``msg`` itself (the simulator never reuses a sent message),
        every further receiver a copy.
        """
        self._check_if_open()
        first = True
        own = self.queue
        for q in self.channel:  # not copied: as VirtualBus.send iterates it
            if q is own:
                continue
            if first:
                copy = msg
                first = False
            else:
                copy = can.Message(
                    timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                    is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                    is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=bytes(msg.data),
                )
            copy.channel = self.channel_id
            copy.is_rx = True
            q.put(copy, True, timeout)


class _FrameQueue(queue.Queue[can.Message]):
    """A receive queue whose ``put`` and ``get_nowait`` skip the condition variables' layers.

    With no bound (the virtual bus's default) they take the queue's lock directly, and ``put``
    notifies a waiting ``get`` only when one is in progress (``get`` counts itself in and out
    under that lock, so no wake-up is lost); about 0.8 against 2 µs for a put and a get here.
    A bounded queue behaves as :class:`queue.Queue` does. Blocking ``get`` is
    :class:`queue.Queue`'s own.

    Args:
        maxsize: As :class:`queue.Queue`'s (0: no bound).
    """

    def __init__(self, maxsize: int = 0) -> None:
        super().__init__(maxsize)
        self._getters = 0  # get() calls in progress, changed under self.mutex

    @property
    def waiting(self) -> int:
        """How many ``get()`` calls are in progress (blocked or about to block)."""
        return self._getters

    def put(self, item: can.Message, block: bool = True, timeout: float | None = None) -> None:
        """As :meth:`queue.Queue.put`."""
        if self.maxsize > 0:
            super().put(item, block, timeout)
            return
        with self.mutex:
            self.queue.append(item)
            self.unfinished_tasks += 1
            if self._getters:
                self.not_empty.notify()

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message:
        """As :meth:`queue.Queue.get` (counted in :attr:`waiting` meanwhile).

        A getter counted in before it checks for an item (both under the lock) is either
        notified by a later put or finds that put's item: an unbounded ``put`` may skip the
        notification only when nobody is counted in.
        """
        with self.mutex:
            self._getters += 1
        try:
            return super().get(block, timeout)
        finally:
            with self.mutex:
                self._getters -= 1

    def get_nowait(self) -> can.Message:
        """As :meth:`queue.Queue.get_nowait`."""
        if self.maxsize > 0:
            return super().get_nowait()
        with self.mutex:
            if not self.queue:
                raise queue.Empty
            item: can.Message = self.queue.popleft()
            return item


_BUS_LOG = logging.getLogger("can.bus")  # where BusABC.recv logs each received frame


class DriverBus(VirtualBus):
    """The drivers' end of the mock's virtual channel: python-can's ``virtual`` bus, leaner.

    It behaves as :class:`~can.interfaces.virtual.VirtualBus` (``can.Bus(interface="virtual")``)
    does, frame for frame: every other bus on the channel gets its own copy of a sent frame,
    stamped with the time of sending (or the frame's own, with ``preserve_timestamps``), and a
    receive returns the frames in order, filtered as set. What costs less on the 500 Hz path:

    * the copy is made field by field instead of with ``copy.deepcopy`` (2 against 6-10 µs a
      frame here);
    * a receive that must not wait (``timeout=0``, the drivers' poll), with no filters set,
      takes the next frame straight from the queue (or returns None when it is empty) without
      the generic receive loop;
    * the receive queue's put and get skip the condition variables' layers (:class:`_FrameQueue`).

    ``MockRig.open_can_bus()`` opens one.
    """

    def __init__(self, channel: str, **kwargs: Any) -> None:
        self._unfiltered = True  # kept by set_filters (BusABC.__init__ calls it)
        super().__init__(channel=channel, **kwargs)
        _replace_queue(self, _FrameQueue(self.queue.maxsize))

    def set_filters(self, filters: can.typechecking.CanFilters | None = None) -> None:
        """As :meth:`can.BusABC.set_filters` (the ``filters`` property sets them here too).

        Also notes whether any are set: :meth:`recv` asks at every poll, and the ``filters``
        property costs a call each time.
        """
        super().set_filters(filters)
        self._unfiltered = self.filters is None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver a copy of ``msg`` to every other bus on the channel (as VirtualBus does).

        Raises:
            can.CanOperationError: A receiver's queue was full (a bounded ``rx_queue_size``).
        """
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for q in self.channel:
            if q is self.queue and not self.receive_own_messages:
                continue
            # Positional (the constructor's documented order): half the cost of keywords.
            copy = can.Message(
                timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
                msg.is_error_frame, self.channel_id, msg.dlc, bytearray(msg.data), msg.is_fd,
                q is not self.queue, msg.bitrate_switch, msg.error_state_indicator,
            )
            try:
                q.put(copy, True, timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """As :meth:`can.BusABC.recv`; ``timeout=0`` without filters takes the short way."""
        if timeout != 0 or not self._unfiltered:
            return super().recv(timeout)
        self._check_if_open()
        q = self.queue
        frames = q.queue
        if not frames:  # a frame being put right now is simply read at the next poll
            return None
        if q.maxsize > 0:
            try:
                msg = q.get_nowait()
            except queue.Empty:  # taken by another reader meanwhile
                return None
        else:  # _FrameQueue.get_nowait, inline
            with q.mutex:
                if not frames:  # taken by another reader meanwhile
                    return None
                msg = frames.popleft()
        if _BUS_LOG.isEnabledFor(self.RECV_LOGGING_LEVEL):
            _BUS_LOG.log(self.RECV_LOGGING_LEVEL, "Received: %s", msg)
        return msg
