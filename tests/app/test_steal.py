"""A loop stop on a virtual machine says how much vCPU time the host took around the stall."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rig.experiments.states import Fault
from rig.experiments.steal import StealWatch, read_steal_s


@dataclass
class _Session:
    fault: Fault | None = None
    notes: list[tuple[float, str]] = field(default_factory=list)


class _Machine:
    """A clock and a steal counter that the test moves."""

    def __init__(self, steal_s: float) -> None:
        self.t = 0.0
        self.steal_s = steal_s

    def now(self) -> float:
        return self.t

    def read(self) -> float:
        return self.steal_s


def _watch(session: _Session, machine: _Machine) -> StealWatch:
    # A period of an hour: the thread never samples by itself; start() and stop() do.
    return StealWatch(session, machine.now, lambda k: k * 0.002, period_s=3600.0,
                      read=machine.read)


def test_a_stall_the_host_took_is_noted_with_its_share() -> None:
    session, machine = _Session(), _Machine(steal_s=12.0)
    watch = _watch(session, machine)
    assert watch.available
    watch.start()  # a sample at t = 0, 12 s of steal since boot
    machine.t, machine.steal_s = 10.05, 12.04  # the host stopped the VM: 40 ms (2 vCPUs)
    session.fault = Fault("loop: a stall of 22.1 ms (limit loop.stall_max_s = 20 ms); ...",
                          tick=5000, t=10.0)
    watch.stop()
    assert watch.note is not None and watch.note.startswith("the host took 40 ms of this ")
    assert watch.note.endswith("the machine was paused, not only this program")
    assert session.notes == [(10.0, watch.note)]
    watch.stop()  # idempotent: noted once
    assert len(session.notes) == 1


def test_a_stall_without_steal_is_said_not_to_be_the_hosts() -> None:
    session, machine = _Session(), _Machine(steal_s=3.0)
    watch = _watch(session, machine)
    watch.start()
    machine.t = 10.05
    session.fault = Fault("loop: 51 overruns in the last 1 s (10% of the ticks; ...)", 5000, 10.0)
    watch.stop()
    assert watch.note is not None and "took 0 ms" in watch.note
    assert watch.note.endswith("not the host's doing")


def test_other_stops_and_machines_without_steal_get_no_note() -> None:
    session, machine = _Session(), _Machine(steal_s=3.0)
    watch = _watch(session, machine)
    watch.start()
    machine.t, machine.steal_s = 10.05, 3.5
    session.fault = Fault("drive: encoder estimates stale (21.1 ms old, limit 6.0 ms)", 5000, 10.0)
    watch.stop()
    assert watch.note is None and session.notes == []
    # Bare metal (no steal since boot) or not Linux (NaN): the runner starts no watch.
    assert not _watch(_Session(), _Machine(steal_s=0.0)).available
    assert not _watch(_Session(), _Machine(steal_s=math.nan)).available


def test_the_counter_reads_proc_stat_where_there_is_one() -> None:
    s = read_steal_s()
    assert math.isnan(s) or s >= 0.0
