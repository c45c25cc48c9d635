"""An in-memory serial port that answers each request byte at once from a table.

No device simulator, no thread and no syscall: a byte written is looked up (by its upper six
bits, an AMT21 request's address) and the reply is queued for the next ``read``. For measuring a
serial driver's own work per tick (``benchmarks/bench_pendulum.py``) and for driver tests that
need replies in a known order (``tests/drivers/test_amt21.py``); the mock backend's serial link
is :mod:`rig.mock.serial_sim`.

    port = AnswerPort({0x54: encode_position_reply(1234)})
    bus = Amt21Bus(port, low_latency=False)
"""

from __future__ import annotations


class AnswerPort:
    """A pyserial-like port answering every written byte from ``replies`` (address → bytes).

    A byte whose address (``byte & 0xFC``) is not in the table gets no reply.
    """

    port = "answer"
    timeout = 0.0
    write_timeout = 0.0

    def __init__(self, replies: dict[int, bytes]) -> None:
        self.replies = replies
        self.buf = b""
        self.is_open = True

    @property
    def in_waiting(self) -> int:
        """Bytes queued for ``read``."""
        return len(self.buf)

    def read(self, n: int) -> bytes:
        """Up to ``n`` queued bytes."""
        data, self.buf = self.buf[:n], self.buf[n:]
        return data

    def write(self, data: bytes) -> int:
        """Queue the reply to each byte; all of ``data`` is taken."""
        for b in data:
            self.buf += self.replies.get(b & 0xFC, b"")
        return len(data)

    def reset_input_buffer(self) -> None:
        """Drop what is queued."""
        self.buf = b""

    def flush(self) -> None:
        """Nothing to flush: writes are answered at once."""

    def close(self) -> None:
        """Mark the port closed."""
        self.is_open = False
