"""What every device class shares: transport ownership, idempotent close, samples, the tap.

The device classes in this package take an already-open transport (a python-can bus or a pyserial
port) and own it from the call on: if the constructor itself raises, it closes the transport too.
:class:`DeviceBase` holds the open/closed state, the context manager and the idempotent
:meth:`DeviceBase.close`; a device implements only :meth:`DeviceBase._close_transport`.

Time is injected: every received sample is stamped with ``time_fn()`` (default
:func:`time.monotonic`) so that a lockstep run has deterministic sample ages. Blocking helpers with
an explicit ``timeout_s`` measure their deadline with :func:`time.monotonic` instead, because they
bound real waiting and a virtual clock would never advance while the caller blocks.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Generic, Self, TypeVar

import serial

from drivers.errors import LinkLostError

try:  # POSIX: tcflush/tcsetattr on a vanished tty raise termios.error, not OSError
    import termios

    _TERMIOS_ERRORS: tuple[type[Exception], ...] = (termios.error,)
except ImportError:  # pragma: no cover - Windows
    _TERMIOS_ERRORS = ()

#: What a pyserial port can raise when the device or adapter is gone; drivers translate these
#: into :class:`~drivers.errors.LinkLostError`.
SERIAL_ERRORS: tuple[type[Exception], ...] = (serial.SerialException, OSError, *_TERMIOS_ERRORS)

#: Traffic tap: called with ``("tx", obj)`` / ``("rx", obj)`` for every CAN frame or serial chunk
#: the driver moves. It must be cheap; it runs on the caller's (control) thread.
Tap = Callable[[str, object], None]

#: A source of time in seconds (monotonic, or a lockstep clock's ``now``).
TimeFn = Callable[[], float]

T = TypeVar("T")

_log = logging.getLogger(__name__)


def record_maker(cls: type[T]) -> Callable[..., T]:
    """A constructor of a frozen, slotted dataclass's instances, from its fields in order.

    The instance is the same as ``cls(*values)`` gives (equal, hashed and printed alike), built
    without the frozen class's ``object.__setattr__`` call per field (about 40 % cheaper: the
    records of every received frame). For dataclasses without ``__post_init__``, field
    converters or ``InitVar`` s only; of two to four fields.

    Raises:
        TypeError: ``cls`` is not such a dataclass.
    """
    klass: Any = cls
    if not (dataclasses.is_dataclass(klass) and getattr(klass, "__slots__", None) is not None
            and not hasattr(klass, "__post_init__")):
        raise TypeError(f"record_maker: {cls!r} is not a slotted dataclass without __post_init__")
    sets = [getattr(klass, f.name).__set__ for f in dataclasses.fields(klass)]
    new: Callable[[type[T]], T] = object.__new__
    if len(sets) == 2:
        s0, s1 = sets

        def make2(a: object, b: object) -> T:
            o = new(cls)
            s0(o, a)
            s1(o, b)
            return o

        return make2
    if len(sets) == 3:
        s0, s1, s2 = sets

        def make3(a: object, b: object, c: object) -> T:
            o = new(cls)
            s0(o, a)
            s1(o, b)
            s2(o, c)
            return o

        return make3
    if len(sets) == 4:
        s0, s1, s2, s3 = sets

        def make4(a: object, b: object, c: object, d: object) -> T:
            o = new(cls)
            s0(o, a)
            s1(o, b)
            s2(o, c)
            s3(o, d)
            return o

        return make4
    raise TypeError(f"record_maker: {cls.__name__} has {len(sets)} fields (2 to 4 supported)")


@dataclass(frozen=True, slots=True)
class Sample(Generic[T]):
    """A decoded value with its receive time and age.

    Attributes:
        value: The decoded record.
        t_rx_s: When the driver received it, from the driver's ``time_fn`` [s].
        age_s: ``time_fn() - t_rx_s`` at the moment the sample was handed out [s].
        stale: True when ``age_s`` exceeds the driver's staleness limit for this message.
    """

    value: T
    t_rx_s: float
    age_s: float
    stale: bool


@dataclass(slots=True)
class Stamped(Generic[T]):
    """Internal store entry: the latest value of one message type and when it arrived."""

    value: T
    t_rx_s: float

    def sample(self, now_s: float, stale_after_s: float) -> Sample[T]:
        """Return the public :class:`Sample` as seen at ``now_s``."""
        t_rx = self.t_rx_s
        age = now_s - t_rx
        return _make_sample(self.value, t_rx, age, age > stale_after_s)


_make_sample: Callable[[object, float, float, bool], Sample[Any]] = record_maker(Sample)


class DeviceBase(ABC):
    """Base of every device class: owns the transport, closes it once, is a context manager.

    Args:
        name: How the device is named in error messages (e.g. ``"odrive node 3 on can0"``).
        time_fn: Stamps received samples [s].
        tap: Optional traffic tap, see :data:`Tap`.
    """

    def __init__(self, name: str, time_fn: TimeFn, tap: Tap | None) -> None:
        self.name = name
        self._time_fn = time_fn
        self._tap = tap
        self._closed = False

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has been called."""
        return self._closed

    def close(self) -> None:
        """Close the transport. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        self._close_transport()

    @abstractmethod
    def _close_transport(self) -> None:
        """Close (shut down) the owned bus or port; called exactly once."""

    def _check_open(self) -> None:
        if self._closed:
            raise LinkLostError(f"{self.name}: used after close()")

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def deadline(timeout_s: float) -> float:
    """Return the wall-clock deadline ``time.monotonic() + timeout_s``.

    Raises:
        ValueError: ``timeout_s`` is negative or not finite.
    """
    if not (timeout_s >= 0.0 and math.isfinite(timeout_s)):
        raise ValueError(f"timeout_s must be a finite number >= 0, got {timeout_s!r}")
    return time.monotonic() + timeout_s


def remaining(deadline_s: float) -> float:
    """Return the wall-clock time left until ``deadline_s`` (never negative) [s]."""
    return max(0.0, deadline_s - time.monotonic())


def close_port_quietly(port: serial.Serial) -> None:
    """Close a serial port; closing must not raise (the port is gone either way)."""
    try:
        port.close()
    except SERIAL_ERRORS as err:
        _log.debug("port close failed: %s", err)


def yield_cpu() -> None:
    """Give the CPU to another runnable thread (e.g. the kernel's tty worker) without sleeping."""
    if hasattr(os, "sched_yield"):
        os.sched_yield()
    else:  # Windows
        time.sleep(0)


def never_wait_in_write(port: serial.Serial, name: str) -> None:
    """Make ``port.write()`` hand the bytes to the OS and return (``write_timeout = 0``).

    With a write timeout (or none), pyserial waits in ``select()`` for the port to be writable
    after each write. On Linux a ``select()`` of a tty first waits until the kernel's input
    worker has delivered any bytes on their way *in*, whatever its timeout, and a busy machine
    runs that worker milliseconds late: an AMT21 request that should take microseconds took
    2.7 ms on the mock, right after a reply that came late. A request of a few bytes always fits
    in the output buffer; :func:`write_all` reports a short write.
    """
    try:
        port.write_timeout = 0
    except (ValueError, AttributeError, serial.SerialException, OSError) as err:
        _log.debug("%s: cannot make writes non-blocking: %s", name, err)


def write_all(port: serial.Serial, data: bytes, name: str) -> None:
    """``port.write(data)``; a write that took only part of ``data`` is a :class:`LinkLostError`.

    Raises:
        LinkLostError: The output buffer took fewer bytes than given (the device or adapter has
            stopped draining it).
        serial.SerialException, OSError: As ``port.write``.
    """
    n = port.write(data)
    if n is not None and n < len(data):
        raise LinkLostError(f"{name}: write incomplete: the output buffer took {n} of "
                            f"{len(data)} bytes")


def io_failed(name: str, what: str, err: BaseException) -> str:
    """The message of a failed read or write: ``"<name>: <what> failed: <err>"``, said once.

    pyserial's own messages may already start so (``SerialException('write failed: [Errno 32]
    Broken pipe')``); the words are not repeated.
    """
    text = str(err)
    head = f"{what} failed"
    return f"{name}: {text}" if text.startswith(head) else f"{name}: {head}: {text}"


def try_low_latency(port: serial.Serial, name: str) -> bool:
    """Ask for the FTDI latency timer at 1 ms (``set_low_latency_mode``); True if granted.

    Ports that cannot (a pty raises ValueError, Windows lacks it) are used as they are.
    """
    try:
        port.set_low_latency_mode(True)
    except (ValueError, OSError, AttributeError, NotImplementedError) as err:
        _log.debug("%s: low-latency mode not available: %s", name, err)
        return False
    return True
