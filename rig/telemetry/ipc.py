"""The run's Arrow IPC stream (``telemetry.arrows``): schema, crash-safe appends, tolerant reading.

The stream is the primary record of a run: one column per channel (SI units, the unit and the
description in each field's metadata; float64, or int64 where :mod:`rig.telemetry.schema` says
so: ``tick`` and ``phase``), the run's ``meta`` dict as JSON in the schema metadata, and one record
batch per writer flush. Each batch is handed to the OS as soon as it is written, so a SIGKILL of
the process loses at most the rows that were still in the ring (one flush period); an ``fsync``
every ``fsync_period_s`` bounds what a power cut can take. A stream that was never closed is
still readable up to its last complete batch (:func:`read_arrow_stream`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import pyarrow as pa

from rig.telemetry import schema as rig_schema
from rig.telemetry.channels import channel
from rig.telemetry.errors import RunFolderError
from rig.telemetry.ring import FloatArray

META_KEY = b"cmg_rig.meta"
FORMAT_KEY = b"cmg_rig.format"
FORMAT_VERSION = b"1"
#: Arrow IPC end-of-stream marker (continuation token + zero length).
_EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"


def _json_default(x: object) -> object:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"meta value of type {type(x).__name__} is not JSON-serialisable")


def encode_meta(meta: Mapping[str, Any]) -> bytes:
    """``meta`` as JSON bytes (numpy arrays become lists).

    Raises:
        TypeError: A value cannot be represented in JSON.
    """
    return json.dumps(dict(meta), default=_json_default, sort_keys=True).encode("utf-8")


def decode_meta(metadata: Mapping[bytes, bytes] | None) -> dict[str, Any]:
    """The ``meta`` dict stored in a schema's metadata ({} when absent)."""
    if not metadata or META_KEY not in metadata:
        return {}
    value = json.loads(metadata[META_KEY].decode("utf-8"))
    return value if isinstance(value, dict) else {}


def make_schema(columns: Sequence[str], meta: Mapping[str, Any]) -> pa.Schema:
    """One field per column, with its unit (and description) as field metadata, ``meta`` attached.

    A column of :data:`rig.telemetry.schema.COLUMNS` gets that schema's dtype, unit and
    description; any other column is float64 with the unit :func:`~rig.telemetry.channels.channel`
    knows.
    """
    fields = []
    for name in columns:
        col = rig_schema.by_name(name)
        if col is None:
            fields.append(pa.field(name, pa.float64(),
                                   metadata={b"unit": channel(name).unit.encode()}))
            continue
        kind = pa.int64() if col.dtype == "int64" else pa.float64()
        fields.append(pa.field(name, kind, metadata={b"unit": col.unit.encode(),
                                                     b"description": col.description.encode()}))
    return pa.schema(fields, metadata={META_KEY: encode_meta(meta), FORMAT_KEY: FORMAT_VERSION})


def rows_to_batch(rows: FloatArray, schema: pa.Schema) -> pa.RecordBatch:
    """A record batch from an ``(n, len(schema))`` float64 array (integer fields cast)."""
    arrays = []
    for j in range(rows.shape[1]):
        col = np.ascontiguousarray(rows[:, j])
        if pa.types.is_integer(schema.field(j).type):
            arrays.append(pa.array(col.astype(np.int64)))
        else:
            arrays.append(pa.array(col))
    return pa.RecordBatch.from_arrays(arrays, schema=schema)


class ArrowStreamWriter:
    """Append record batches to an Arrow IPC stream file, each one handed to the OS at once.

    Args:
        path: File to create (overwritten).
        schema: From :func:`make_schema`.
        fsync_period_s: ``fsync`` at most this often (0: after every batch; None: never).
    """

    def __init__(self, path: Path, schema: pa.Schema, *, fsync_period_s: float | None = 1.0):
        self.path = Path(path)
        self.schema = schema
        self._fsync_period_s = fsync_period_s
        self._file: IO[bytes] = self.path.open("wb")
        self._writer = pa.ipc.new_stream(self._file, schema)
        # pyarrow writes the schema lazily with the first batch: write an empty one now, so the
        # column names and the meta are on disk even if the run dies before the first flush
        self._writer.write_batch(pa.RecordBatch.from_pylist([], schema=schema))
        self._file.flush()
        self._last_fsync = time.monotonic()
        self.rows_written = 0
        self.batches_written = 0
        self._closed = False

    def write(self, rows: FloatArray) -> None:
        """Append one batch (no-op for zero rows) and flush it to the OS."""
        if rows.shape[0] == 0:
            return
        self._writer.write_batch(rows_to_batch(rows, self.schema))
        self._file.flush()
        self.rows_written += rows.shape[0]
        self.batches_written += 1
        if self._fsync_period_s is not None:
            now = time.monotonic()
            if now - self._last_fsync >= self._fsync_period_s:
                os.fsync(self._file.fileno())
                self._last_fsync = now

    def close(self) -> None:
        """Write the end-of-stream marker, fsync and close (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()


@dataclass(frozen=True)
class ArrowStreamContents:
    """What :func:`read_arrow_stream` found.

    Attributes:
        table: Every complete batch, concatenated (zero rows if none).
        meta: The run's ``meta`` from the schema metadata.
        complete: True when the stream ended with its end-of-stream marker (closed cleanly);
            False after a crash or kill (the table then ends at the last complete batch).
        batches: How many non-empty batches were read.
    """

    table: pa.Table
    meta: dict[str, Any]
    complete: bool
    batches: int


def read_arrow_stream(path: Path) -> ArrowStreamContents:
    """Read an Arrow IPC stream, tolerating a missing end marker and a truncated last batch.

    Raises:
        RunFolderError: The file is missing or does not even hold a complete schema.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise RunFolderError(f"{path}: cannot read the telemetry stream ({err})") from err
    try:
        reader = pa.ipc.open_stream(pa.BufferReader(data))
    except (pa.ArrowInvalid, OSError) as err:
        raise RunFolderError(
            f"{path}: not an Arrow IPC stream, or no complete schema ({err})"
        ) from err
    batches: list[pa.RecordBatch] = []
    truncated = False
    while True:
        try:
            batch = reader.read_next_batch()
        except StopIteration:
            break
        except (pa.ArrowInvalid, OSError):
            truncated = True  # a partly written last batch: keep what was complete
            break
        if batch.num_rows:
            batches.append(batch)
    schema = reader.schema
    table = pa.Table.from_batches(batches, schema=schema)
    return ArrowStreamContents(
        table=table,
        meta=decode_meta(schema.metadata),
        complete=(not truncated) and data.endswith(_EOS),
        batches=len(batches),
    )
