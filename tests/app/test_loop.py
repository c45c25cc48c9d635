"""The real-time section says in its notes what it asked for and what it got."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import threading

import pytest

from rig.loop import RealtimeGrant, realtime_section


def test_priority_zero_is_noted_and_everything_is_restored():
    switch = sys.getswitchinterval()
    with realtime_section(0, None, enabled=True) as grant:
        assert not gc.isenabled()
        assert abs(sys.getswitchinterval() - 1e-4) < 1e-9
    assert "SCHED_FIFO not requested (loop.realtime_priority = 0)" in grant.notes
    assert sys.getswitchinterval() == switch and gc.isenabled()


def test_lockstep_section_asks_for_nothing():
    with realtime_section(50, 0, enabled=False) as grant:
        pass
    assert not any("SCHED_FIFO" in n or "pinned" in n for n in grant.notes)


def test_hooks_run_at_most_half_a_period_ahead():
    """0.8 ms ahead at 500 Hz; at 2 kHz in the middle of the period (after the previous tick's
    requests have had time to cross the ptys), not right after the previous tick."""
    from rig.clock import RealtimeClock, hook_lead_for

    assert hook_lead_for(500.0) == 8e-4
    assert hook_lead_for(2000.0) == 2.5e-4
    clock = RealtimeClock.for_loop(4000.0, spin_s=1e-4)
    assert clock.hook_lead_s == 1.25e-4 and clock.spin_s == 1e-4


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to choose from")
def test_a_pinned_loop_keeps_the_runs_other_threads_and_children_off_its_cpu() -> None:
    cpu = max(os.sched_getaffinity(0))
    before = os.sched_getaffinity(0)
    seen: dict[str, set[int]] = {}
    ready, go = threading.Event(), threading.Event()

    def other() -> None:
        ready.set()
        go.wait(10.0)
        seen["thread"] = os.sched_getaffinity(0)

    t = threading.Thread(target=other)
    t.start()
    ready.wait(10.0)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        with realtime_section(0, cpu, enabled=True) as grant:
            assert os.sched_getaffinity(0) == {cpu}
            go.set()
            t.join(10.0)
            assert seen["thread"] == before - {cpu}
            assert os.sched_getaffinity(child.pid) == before - {cpu}
        assert f"pinned to CPU {cpu}" in grant.notes
        assert any(n.startswith("the run's other threads and processes (")
                   and n.endswith(f"kept off CPU {cpu}") for n in grant.notes)
        # All as it was after the section.
        assert os.sched_getaffinity(0) == before
        assert os.sched_getaffinity(child.pid) == before
    finally:
        go.set()
        child.kill()
        child.wait()


def _fifo_allowed() -> bool:
    try:
        before = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (AttributeError, PermissionError, OSError):
        return False
    os.sched_setscheduler(0, *before)
    return True


class _Waiting:
    """A Python thread of this process that waits until told to go."""

    def __init__(self) -> None:
        self.ready, self.go = threading.Event(), threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.ready.wait(10.0)

    def _run(self) -> None:
        self.ready.set()
        self.go.wait(10.0)

    def policy(self) -> tuple[int, int]:
        tid = self.thread.native_id
        assert tid is not None
        return os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority

    def stop(self) -> None:
        self.go.set()
        self.thread.join(10.0)


@pytest.mark.skipif(not _fifo_allowed(), reason="SCHED_FIFO is not granted here")
def test_real_time_gives_the_processs_other_python_threads_priority_1_and_restores_them() -> None:
    """They share the interpreter lock: one that holds it must not be queued behind another
    process while the loop waits for it."""
    helper = _Waiting()
    before = helper.policy()
    try:
        with realtime_section(50, None, enabled=True) as grant:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert helper.policy() == (os.SCHED_FIFO, 1)
        assert any(n.startswith("the process's other Python threads (") and "SCHED_FIFO 1" in n
                   for n in grant.notes)
        assert helper.policy() == before
        assert os.sched_getscheduler(0) != os.SCHED_FIFO
    finally:
        helper.stop()


def test_refused_real_time_leaves_the_other_threads_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    if not hasattr(os, "sched_setscheduler"):
        pytest.skip("no sched_setscheduler on this platform")
    helper = _Waiting()
    before = helper.policy()

    def refuse(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    try:
        monkeypatch.setattr(os, "sched_setscheduler", refuse)
        with realtime_section(50, None, enabled=True) as grant:
            assert helper.policy() == before
        monkeypatch.undo()
        assert any(n.startswith("SCHED_FIFO not granted (Operation not permitted)")
                   for n in grant.notes)
        assert not any("other Python threads" in n for n in grant.notes)
    finally:
        helper.stop()


def test_the_loop_spins_its_fallback_only_without_real_time() -> None:
    assert RealtimeGrant(fifo=True).spin_s(3e-4, 2e-3) == 3e-4
    assert RealtimeGrant(fifo=False).spin_s(3e-4, 2e-3) == 2e-3
    assert RealtimeGrant(fifo=False).spin_s(3e-4, None) == 3e-4


def test_the_kernels_preemption_model_is_read_from_what_linux_tells() -> None:
    from rig.loop import kernel_preemption, preemption_note

    dynamic_none = ("CONFIG_PREEMPT_BUILD=y\nCONFIG_PREEMPT_NONE=y\n# CONFIG_PREEMPT is not set\n"
                    "CONFIG_PREEMPTION=y\nCONFIG_PREEMPT_DYNAMIC=y\n")
    # The development VM: a PREEMPT_DYNAMIC kernel built with none as its default.
    assert kernel_preemption(None, "console=ttyS0 reboot=k", dynamic_none) == "none"
    # Booted with preempt=full, or switched at run time (debugfs, the current one bracketed).
    assert kernel_preemption(None, "console=ttyS0 preempt=full", dynamic_none) == "full"
    assert kernel_preemption("none voluntary (full) lazy", "preempt=none", dynamic_none) == "full"
    # preempt= means nothing to a kernel without PREEMPT_DYNAMIC; PREEMPT_RT wins over all.
    assert kernel_preemption(None, "preempt=full", "CONFIG_PREEMPT_VOLUNTARY=y\n") == "voluntary"
    assert kernel_preemption("(none) voluntary full", None,
                             "CONFIG_PREEMPT_RT=y\nCONFIG_PREEMPT=y\n") == "rt"
    assert kernel_preemption(None, None, "CONFIG_PREEMPT=y\n") == "full"
    assert kernel_preemption(None, "preempt=voluntary", None) == "voluntary"  # config unknown
    assert kernel_preemption(None, "quiet", None) is None
    assert kernel_preemption(None, None, None) is None
    # What the run log says: advice for none and voluntary, the model alone otherwise.
    none = preemption_note("none")
    assert none is not None and none.startswith("kernel preemption: none (")
    assert "preempt=full" in none and "docs/hardware.md" in none
    assert "preempt=full" in (preemption_note("voluntary") or "")
    assert preemption_note("rt") == "kernel preemption: rt"
    assert preemption_note(None) is None


def test_a_real_time_section_notes_the_kernels_preemption_model_where_linux_tells_it() -> None:
    import sys

    from rig.loop import _read_kernel_preemption, preemption_note, realtime_section

    with realtime_section(0, None, enabled=True) as grant:
        pass
    expected = preemption_note(_read_kernel_preemption()) if sys.platform.startswith("linux") \
        else None
    kernel = [n for n in grant.notes if n.startswith("kernel preemption")]
    assert kernel == ([] if expected is None else [expected])
    with realtime_section(0, None, enabled=False) as grant:  # lockstep: nothing asked
        pass
    assert not any(n.startswith("kernel preemption") for n in grant.notes)


def test_the_grants_warnings_are_its_notes_the_operator_sees_at_once() -> None:
    from rig.loop import RealtimeGrant

    grant = RealtimeGrant()
    grant.notes.append("SCHED_FIFO priority 50 granted")
    grant.warn("CPU affinity 7 not granted ([Errno 22] Invalid argument)")
    assert grant.notes == ["SCHED_FIFO priority 50 granted",
                           "CPU affinity 7 not granted ([Errno 22] Invalid argument)"]
    assert grant.warnings == ["CPU affinity 7 not granted ([Errno 22] Invalid argument)"]
