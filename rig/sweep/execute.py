"""The runs of a sweep on an executor, the sweep folder, and resuming it.

The sweep folder (``<out>/sweep_<targets>_<fingerprint>/``, the same for the same sweep, so
that running the command again resumes it):

* ``sweep.json``: what was asked for (:meth:`~rig.sweep.spec.SweepSpec.describe`);
* ``rows.jsonl``: one line per finished run, appended as each run ends (the resume reads it);
* ``sweep.parquet``: one row per run, in plan order: the swept values, the seed, the outcome
  and its reason, the run folder, the wall and CPU time and every headline metric; written at the
  end, also after Ctrl-C;
* ``runs/<index>/<run folder>``: each run's folder (only its manifest and events with
  ``--keep metrics``).

The executor is a :class:`concurrent.futures.ProcessPoolExecutor` (its worker processes are
started once and reused for every run; they are forked from a ``forkserver`` that has imported
the run path once for the whole sweep, :mod:`rig.sweep.warm`) or, with ``--dask ADDRESS``, a
Dask cluster's (``distributed.Client(ADDRESS).get_executor()``). At most two runs per worker
are in flight, so that Ctrl-C leaves little to cancel: the runs already going finish (a second
Ctrl-C abandons them), and the next invocation runs only the points without a row.

SIGTERM (``kill``, a batch scheduler ending the job, ``timeout``) and SIGHUP (the terminal
closed) stop a sweep as Ctrl-C does, while :func:`run_sweep` runs on the main thread: the runs
under way finish and are recorded, ``sweep.parquet`` is written, and the command exits with
128 + the signal's number (143, 129; 130 after Ctrl-C). The pool's forkserver and workers ignore
both, so that a signal to the whole process group (as ``scancel`` sends it) does not cut short
the runs the sweep waits for; a second signal or Ctrl-C to the command ends them (SIGKILL to
its own workers).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from rig.errors import ConfigError, RigError
from rig.sweep.spec import Plan
from rig.sweep.warm import pool_context
from rig.sweep.worker import init_worker, run_job, sweep_leftovers, worker_of
from rig.terminal import Terminal

Keep = Literal["all", "metrics"]

#: A run that was running on this many pools that broke (none by its own worker's end) fails.
BROKEN_MAX = 3

#: The leading columns of sweep.parquet (the swept keys follow ``seed``).
LEAD = ("index", "experiment", "controller", "seed")
#: The columns after the swept keys, before the metrics.
TAIL = ("outcome", "reason", "run_dir", "wall_s", "cpu_s")


@dataclass
class SweepResult:
    """What a sweep left.

    Attributes:
        folder: The sweep folder.
        rows: Every finished run's row, in plan order.
        ran: Runs done by this invocation.
        resumed: Runs found done from an earlier one.
        interrupted: Stopped by Ctrl-C, SIGTERM or SIGHUP before every run was done.
        signal: Which stopped it (``"SIGINT"``, ``"SIGTERM"``, ``"SIGHUP"``), or None.
        wall_s: Wall time of this invocation's runs.
    """

    folder: Path
    rows: list[dict[str, Any]]
    ran: int = 0
    resumed: int = 0
    interrupted: bool = False
    signal: str | None = None
    wall_s: float = 0.0
    outcomes: dict[str, int] = field(default_factory=dict)


def sweep_folder(out: Path, plan: Plan) -> Path:
    """``<out>/sweep_<targets>_<fingerprint>``."""
    from rig.telemetry.run_folder import sanitize

    names = "+".join(sanitize(n.replace(":", "-")) for n in plan.spec.targets)
    return out / f"sweep_{names[:60]}_{plan.spec.fingerprint()}"


def read_rows(folder: Path) -> dict[int, dict[str, Any]]:
    """The finished runs of ``rows.jsonl`` by index (a line cut short by a kill is skipped)."""
    path = folder / "rows.jsonl"
    out: dict[int, dict[str, Any]] = {}
    if not path.is_file():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and isinstance(row.get("index"), int):
            out[row["index"]] = row
    return out


def write_parquet(folder: Path, rows: list[dict[str, Any]], keys: list[str]) -> Path:
    """``sweep.parquet``: the rows in plan order, the columns in a fixed order."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names: list[str] = [*LEAD, *keys, *TAIL]
    metrics = sorted({k for r in rows for k in r if k not in names and k != "traceback"})
    cols: dict[str, list[Any]] = {n: [r.get(n) for r in rows] for n in [*names, *metrics]}
    arrays = {}
    for n, values in cols.items():
        if n in metrics or n in ("wall_s", "cpu_s"):
            arrays[n] = pa.array([None if v is None else float(v) for v in values],
                                 type=pa.float64())
        elif n == "seed" or n == "index":
            arrays[n] = pa.array(values, type=pa.int64())
        else:
            try:
                arrays[n] = pa.array(values)
            except (pa.ArrowInvalid, pa.ArrowTypeError):
                arrays[n] = pa.array([None if v is None else str(v) for v in values],
                                     type=pa.string())
    path = folder / "sweep.parquet"
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(pa.table(arrays), tmp)
    os.replace(tmp, path)
    return path


#: Signals that stop a sweep as Ctrl-C does: SIGTERM, and SIGHUP (its terminal closed).
TERM_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where Ctrl-C's KeyboardInterrupt would be (the same stop).

    Args:
        signum: The signal.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While inside, :data:`TERM_SIGNALS` raise :class:`Terminated` on the main thread.

    The handlers before are restored after. On SIGHUP the output that went to the terminal goes
    to ``/dev/null`` from then on (the writes would fail). Elsewhere than on the main thread
    (where Python runs signal handlers) it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    from rig.terminal import detach_from_terminal, terminal_fds

    ttys = terminal_fds()  # asked now: after a hang-up isatty says no

    def _term(signum: int, _frame: object) -> None:
        if signum == getattr(signal, "SIGHUP", None):
            detach_from_terminal(ttys)
        raise Terminated(signum)

    previous = {s: signal.signal(s, _term) for s in TERM_SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _executor(workers: int, dask: str | None) -> tuple[cf.Executor, Any]:
    """The executor, and the Dask client to close (None for the local pool)."""
    if dask is None:
        return cf.ProcessPoolExecutor(max_workers=workers, mp_context=pool_context(),
                                      initializer=init_worker), None
    try:
        from distributed import Client
    except ImportError as err:
        raise ConfigError("command line: --dask needs the dask extra: pip install "
                          "'cmg-rig[dask]'") from err
    try:
        client = Client(dask, timeout=10)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as err:
        raise RigError(f"--dask {dask}: cannot reach the scheduler ({err})") from err
    return client.get_executor(), client  # type: ignore[no-untyped-call]


def _kill(executor: cf.Executor) -> None:
    """SIGKILL a local pool's worker processes: after a second Ctrl-C, or a broken pool."""
    procs = getattr(executor, "_processes", None) or {}
    for p in list(procs.values()):
        with contextlib.suppress(Exception):
            p.kill()


def run_sweep(plan: Plan, out: Path, term: Terminal, *, workers: int | None = None,
              dask: str | None = None, keep: Keep = "all",
              folder: Path | None = None) -> SweepResult:
    """Run every run of ``plan`` not already done in its folder.

    Args:
        plan: The validated plan.
        out: Parent folder of the sweep folder.
        term: The console (a progress bar on a terminal, a line per run otherwise).
        workers: Worker processes (default: the CPUs); ignored with ``dask``.
        dask: A Dask scheduler's address, or None for the local pool.
        keep: ``all`` run folders, or only their ``metrics`` (manifest and events).
        folder: The sweep folder (default: :func:`sweep_folder`).

    Raises:
        ConfigError: The folder holds another sweep, or cannot be written.
    """
    folder = folder or sweep_folder(out, plan)
    spec = plan.spec
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot create the sweep folder ({err.strerror})") \
            from err
    desc = spec.describe()
    desc["runs"] = len(plan.jobs)
    spec_path = folder / "sweep.json"
    if spec_path.is_file():
        old = json.loads(spec_path.read_text(encoding="utf-8"))
        if old.get("fingerprint") != desc["fingerprint"]:
            raise ConfigError(f"{folder}: holds another sweep (fingerprint "
                              f"{old.get('fingerprint')}); choose another --out")
    desc["keep"] = keep
    spec_path.write_text(json.dumps(desc, indent=1, default=str), encoding="utf-8")
    done = {i: r for i, r in read_rows(folder).items() if i < len(plan.jobs)}
    pending = [j for j in plan.jobs if j.index not in done]
    n_workers = max(1, workers or os.cpu_count() or 1)
    result = SweepResult(folder, [], resumed=len(done))
    where = f"Dask scheduler {dask}" if dask else f"{n_workers} worker process" + \
        ("es" if n_workers > 1 else "")
    term.line(f"sweep {folder}: {len(plan.jobs)} runs"
              + (f", {len(done)} done earlier (resuming)" if done else "")
              + f"; {len(pending)} to run on {where}")
    rows: dict[int, dict[str, Any]] = dict(done)
    if pending:
        t0 = time.perf_counter()
        try:
            with sigterm_as_interrupt():
                _run_pending(plan, pending, folder, term, rows, result, n_workers, dask, keep)
        finally:
            sweep_leftovers(folder)
            result.wall_s = time.perf_counter() - t0
            result.rows = [rows[i] for i in sorted(rows)]
            write_parquet(folder, result.rows, plan.keys)
    else:
        result.rows = [rows[i] for i in sorted(rows)]
        write_parquet(folder, result.rows, plan.keys)
    for r in result.rows:
        result.outcomes[r.get("outcome", "?")] = result.outcomes.get(r.get("outcome", "?"), 0) + 1
    return result


def _run_pending(plan: Plan, pending: list[Any], folder: Path, term: Terminal,
                 rows: dict[int, dict[str, Any]], result: SweepResult, n_workers: int,
                 dask: str | None, keep: Keep) -> None:
    spec = plan.spec
    total = len(plan.jobs)
    executor, client = _executor(n_workers, dask)
    in_flight_max = 2 * n_workers if dask is None else 4 * n_workers
    queue = list(pending)
    running: dict[cf.Future[dict[str, Any]], Any] = {}
    t0 = time.perf_counter()
    log_path = folder / "rows.jsonl"
    cut = log_path.is_file() and log_path.stat().st_size > 0 and \
        not log_path.read_bytes().endswith(b"\n")
    broke: dict[int, int] = {}  # per run: how many pools broke while it was running on them
    log = log_path.open("a", encoding="utf-8")
    if cut:  # a line cut short by a kill: end it, so that the next row starts a line
        log.write("\n")

    def submit() -> None:
        while queue and len(running) < in_flight_max:
            job = queue.pop(0)
            fut = executor.submit(run_job, job, folder, steady_start=spec.steady_start,
                                  duration_s=spec.duration_s, keep=keep)
            running[fut] = job

    def record(row: dict[str, Any]) -> None:
        rows[row["index"]] = row
        log.write(json.dumps(row, default=str) + "\n")
        log.flush()
        result.ran += 1

    def eta() -> float | None:
        if not result.ran:
            return None
        return (time.perf_counter() - t0) / result.ran * (len(queue) + len(running))

    try:
        with _closing(executor, client), term.progress(refresh_hz=2.0):
            bar = term.add_bar("sweep", total)
            term.update_bar(bar, len(rows), total, left_s=None, phase="")

            def finish(row: dict[str, Any]) -> None:
                record(row)
                _say(term, row, len(rows), total, eta())
                term.update_bar(bar, len(rows), total, left_s=eta(),
                                phase=f"{row['controller']} {row['outcome']}")

            submit()
            while running:
                finished, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
                lost: list[Any] = []  # runs on a pool that broke: whose worker died, below
                for fut in finished:
                    job = running.pop(fut)
                    try:
                        row = fut.result()
                    except BrokenProcessPool:
                        lost.append(job)
                        continue
                    except Exception as err:  # noqa: BLE001 - e.g. Dask's worker lost
                        row = _failed_row(job, f"worker: {type(err).__name__}: {err}")
                    finish(row)
                if isinstance(executor, cf.ProcessPoolExecutor) and _broken(executor):
                    # A worker died: the pool is broken, and fails every run on it. The run
                    # whose worker it was is recorded as failed; the others run again on a new
                    # pool. The pool SIGTERMs its other workers, which ignore it (init_worker):
                    # they are alive until killed here (or the pool would wait for them for
                    # ever), which is how the dead one is told apart.
                    pids = _worker_pids(executor)
                    ended = _ended_workers(executor)
                    _kill(executor)
                    executor.shutdown(wait=False, cancel_futures=True)
                    lost += running.values()
                    running.clear()
                    for job in reversed(lost):
                        pid = worker_of(folder, job.index, forget=True)
                        if pid is not None and pid in ended:
                            finish(_failed_row(job, f"its worker process (pid {pid}) ended: "
                                                    f"{_exit_text(ended[pid])}"))
                            continue
                        if pid is not None and pid in pids:  # it ran on that pool: a suspect
                            broke[job.index] = broke.get(job.index, 0) + 1
                        if broke.get(job.index, 0) >= BROKEN_MAX:
                            finish(_failed_row(job, f"worker: it was running on {BROKEN_MAX} "
                                                    "pools that broke, though its own worker "
                                                    "did not end"))
                        else:  # again; one that had not started yet is not a suspect
                            queue.insert(0, job)
                    executor, client = _executor(n_workers, dask)
                else:
                    for job in lost:  # not from a local pool: nothing to tell them apart by
                        finish(_failed_row(job, "worker: BrokenProcessPool"))
                submit()
    except KeyboardInterrupt as stop:
        result.interrupted = True
        result.signal = signal.Signals(stop.signum).name if isinstance(stop, Terminated) \
            else "SIGINT"
        what = f"terminated ({result.signal})" if isinstance(stop, Terminated) \
            else "interrupted"
        queue.clear()
        for fut in list(running):
            if fut.cancel():
                running.pop(fut)
        if running:
            term.line(f"{what}: waiting for the {len(running)} runs under way (Ctrl-C or "
                      "SIGTERM again to abandon them); the next `rig sweep` with the same "
                      "options resumes", "warning")
            try:
                for fut in cf.as_completed(list(running)):
                    with contextlib.suppress(Exception):
                        record(fut.result())
            except KeyboardInterrupt:
                _kill(executor)
        else:
            term.line(f"{what}; the next `rig sweep` with the same options resumes", "warning")
    finally:
        log.close()


def _failed_row(job: Any, reason: str) -> dict[str, Any]:
    """The row of a run that did not return one (its worker failed)."""
    return {"index": job.index, "experiment": job.target.name, "controller": job.controller,
            "seed": job.seed, **job.values, "outcome": "failed", "run_dir": None,
            "wall_s": None, "cpu_s": None, "reason": reason}


def _worker_pids(executor: cf.ProcessPoolExecutor) -> set[int]:
    """The pids of the pool's worker processes (ended or not)."""
    return {p.pid for p in list((getattr(executor, "_processes", None) or {}).values())
            if p.pid is not None}


def _ended_workers(executor: cf.ProcessPoolExecutor) -> dict[int, int]:
    """The exit code of each of the pool's worker processes that have ended, by pid."""
    out: dict[int, int] = {}
    for p in list((getattr(executor, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            code = p.exitcode
            if code is not None and p.pid is not None:
                out[p.pid] = code
    return out


def _exit_text(code: int) -> str:
    """``killed by SIGKILL`` (the kernel's out-of-memory killer sends it), ``exit code 3``."""
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        hint = " (the kernel's out-of-memory killer sends it)" if -code == signal.SIGKILL else ""
        return f"killed by {name}{hint}"
    return f"exit code {code}"


def _broken(executor: cf.ProcessPoolExecutor) -> bool:
    return bool(getattr(executor, "_broken", False))


@contextlib.contextmanager
def _closing(executor: cf.Executor, client: Any) -> Iterator[None]:
    try:
        yield
    finally:
        if client is None:
            executor.shutdown(wait=False, cancel_futures=True)
        else:  # Dask's ClientExecutor.shutdown takes no cancel_futures
            executor.shutdown(wait=False)
        if client is not None:
            client.close()


def _say(term: Terminal, row: dict[str, Any], done: int, total: int,
         left_s: float | None) -> None:
    """One line per finished run in plain output (the bar says it on a terminal)."""
    if not term.plain:
        if row.get("outcome") == "failed":
            term.line(f"  run {row['index']} failed: {row.get('reason')}", "error")
        return
    from rig.terminal import format_left

    vals = " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in row.items() if "." in k and k not in ("run_dir",))
    esc = row.get("escape_time_50_s")
    extra = f"; escape 50 % {esc:.3f} s" if isinstance(esc, float) else ""
    why = f": {row.get('reason')}" if row.get("outcome") != "completed" else ""
    term.line(f"[{done}/{total}] {row['experiment']} {row['controller']} seed "
              f"{row['seed']} {vals} {row.get('outcome')}{why}{extra} "
              f"({format_left(left_s)})")
