"""What a live viewer's feed is told and what it reports: :class:`LiveOptions`, :class:`LiveStats`.

Kept apart from :mod:`rig.telemetry.rerun_live` (which imports rerun, half a second) so that a
process that only reads the figures (the control process, whose writer's child feeds the viewer)
never imports rerun.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class LiveStats:
    """Counters of a :class:`~rig.telemetry.rerun_live.LiveSink` (since it was created).

    Each counter has one writing thread: ``offered``/``queue_full_*`` the writer thread, the
    others the live thread.
    """

    offered_batches: int = 0
    queue_full_batches: int = 0
    queue_full_rows: int = 0
    sent_batches: int = 0
    stalled_batches: int = 0
    stalled_rows: int = 0
    stalls: int = 0
    errors: int = 0
    last_error: str | None = None

    @property
    def dropped_batches(self) -> int:
        """Batches the viewer never got (queue full, viewer stalled, or a send error)."""
        return self.queue_full_batches + self.stalled_batches + self.errors

    @property
    def dropped_rows(self) -> int:
        """Rows in the batches dropped because of a full queue or a stalled viewer."""
        return self.queue_full_rows + self.stalled_rows


@dataclass(frozen=True)
class LiveOptions:
    """How a :class:`~rig.telemetry.rerun_live.LiveSink` feeds its viewer.

    Attributes:
        backlog_batches: Queue length between the writer thread and the live thread (32
            batches: 1.6 s at the writer's default 50 ms); a batch offered to a full queue is
            dropped.
        flush_timeout_s: A gRPC flush slower than this marks the viewer as stalled; batches
            are then dropped until a flush succeeds again.
        end_timeout_s: How long the end of a run waits for the live thread to send what is
            queued (then it leaves the daemon thread behind).
        min_period_s: The live thread sends at most this often, joining the batches queued
            meanwhile (the viewer needs no more than ~10 updates a second).
        geometry_rate_hz: Rate of the 3D scene.
    """

    backlog_batches: int = 32
    flush_timeout_s: float = 0.25
    end_timeout_s: float = 2.0
    min_period_s: float = 0.1
    geometry_rate_hz: float = 50.0
