"""Names of the files in a run folder that the telemetry package writes or reads."""

from __future__ import annotations

ARROWS_NAME = "telemetry.arrows"  # Arrow IPC stream, appended every flush (primary record)
PARQUET_NAME = "telemetry.parquet"  # the whole table, written when the writer closes
RRD_NAME = "recording.rrd"  # rerun recording with the blueprint
EVENTS_NAME = "events.jsonl"  # TelemetryWriter.event(), one JSON object a line
MANIFEST_NAME = "manifest.json"  # written by the runner
REPORT_NAME = "report.md"  # written by rig report
