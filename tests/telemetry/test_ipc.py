from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from rig.telemetry.errors import RunFolderError
from rig.telemetry.ipc import ArrowStreamWriter, encode_meta, make_schema, read_arrow_stream

COLS = ("t", "gamma", "gamma_dot", "M_est", "delta_O", "Omega_2", "mystery")


def _batches(n_batches: int, rows: int = 7) -> list[np.ndarray]:
    k = np.arange(n_batches * rows, dtype=float)
    full = np.column_stack([k * (j + 1) for j in range(len(COLS))])
    return [full[i * rows : (i + 1) * rows] for i in range(n_batches)]


def test_schema_carries_units_and_meta():
    meta = {"rate_hz": 500.0, "gimbal_axes": np.array([[0.0, 0.0, 1.0]]), "name": "x"}
    schema = make_schema(COLS, meta)
    units = {f.name: f.metadata[b"unit"].decode() for f in schema}
    assert units == {"t": "s", "gamma": "rad", "gamma_dot": "rad/s", "M_est": "N m",
                     "delta_O": "1", "Omega_2": "rad/s", "mystery": ""}  # fmt: skip
    assert all(f.type == pa.float64() for f in schema)
    with pytest.raises(TypeError, match="not JSON"):
        encode_meta({"bad": object()})


def test_closed_stream_round_trips(tmp_path):
    path = tmp_path / "s.arrows"
    w = ArrowStreamWriter(path, make_schema(COLS, {"rate_hz": 500.0}), fsync_period_s=0)
    for b in _batches(4):
        w.write(b)
    w.write(np.empty((0, len(COLS))))  # no-op
    w.close()
    w.close()  # idempotent
    got = read_arrow_stream(path)
    assert got.complete and got.batches == 4
    assert got.meta == {"rate_hz": 500.0}
    np.testing.assert_array_equal(
        np.column_stack([got.table.column(c).to_numpy() for c in COLS]), np.concatenate(_batches(4))
    )


def test_unclosed_stream_is_readable_up_to_every_flushed_batch(tmp_path):
    """What a SIGKILL leaves: no end-of-stream marker, maybe half a batch at the end."""
    path = tmp_path / "s.arrows"
    w = ArrowStreamWriter(path, make_schema(COLS, {}), fsync_period_s=None)
    sizes = [path.stat().st_size]
    for b in _batches(5):
        w.write(b)  # every batch reaches the OS at once (no close)
        sizes.append(path.stat().st_size)
    data = path.read_bytes()
    want = np.concatenate(_batches(5))[:, 0]

    got = read_arrow_stream(path)
    assert not got.complete and got.batches == 5
    np.testing.assert_array_equal(got.table.column("t").to_numpy(), want)

    # cut the file anywhere inside the last batch: the first four survive, untouched
    for cut in range(sizes[4] + 1, sizes[5], 37):
        (tmp_path / "cut.arrows").write_bytes(data[:cut])
        got = read_arrow_stream(tmp_path / "cut.arrows")
        assert not got.complete and got.batches == 4, cut
        np.testing.assert_array_equal(got.table.column("t").to_numpy(), want[:28])
    # exactly at a batch boundary
    (tmp_path / "cut.arrows").write_bytes(data[: sizes[2]])
    assert read_arrow_stream(tmp_path / "cut.arrows").batches == 2
    # only the schema: an empty table with the right columns
    (tmp_path / "cut.arrows").write_bytes(data[: sizes[0]])
    got = read_arrow_stream(tmp_path / "cut.arrows")
    assert got.table.num_rows == 0 and got.table.column_names == list(COLS)
    w.close()


@pytest.mark.parametrize("content", [b"", b"\x00" * 5, b"not arrow at all, not at all"])
def test_no_schema_is_a_run_folder_error(tmp_path, content):
    path = tmp_path / "s.arrows"
    path.write_bytes(content)
    with pytest.raises(RunFolderError, match="s.arrows"):
        read_arrow_stream(path)


def test_missing_file_is_a_run_folder_error(tmp_path):
    with pytest.raises(RunFolderError, match="cannot read"):
        read_arrow_stream(tmp_path / "nope.arrows")
