from __future__ import annotations

import pytest

import rig.telemetry


@pytest.mark.parametrize("name", rig.telemetry.__all__)
def test_every_public_name_resolves(name):
    obj = getattr(rig.telemetry, name)
    assert obj.__name__ == name


def test_docs_list_every_schema_column() -> None:
    """docs/telemetry.md holds the schema's table, as the schema prints it."""
    from pathlib import Path

    from rig.telemetry.schema import COLUMNS, markdown_table

    doc = (Path(__file__).resolve().parents[2] / "docs" / "telemetry.md").read_text("utf-8")
    begin, end = "<!-- schema:begin -->\n", "<!-- schema:end -->"
    table = doc[doc.index(begin) + len(begin):doc.index(end)]
    assert table == markdown_table(), "regenerate the table: rig.telemetry.schema.markdown_table()"
    assert all(c.unit for c in COLUMNS) and all(c.description for c in COLUMNS)
