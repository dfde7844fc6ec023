"""Names of the files vctlog writes for a recording (``OUT/<stem>/`` in the nightly, the
folder given to ``vctlog ingest --out``) and for a night (``OUT/``); docs/formats.md describes
each. The commands, the API and the pipeline stages all take them from here."""

CHANNELS = "channels.mcap"
FITS = "fits.parquet"
REPLAY = "replay.parquet"
REPLAY_TRACES = "replay_traces.parquet"
"""The time series behind the replay table's own replays (for the ``.rrd`` and the report)."""
DRIFT = "drift.parquet"
REPORT = "report.html"


def rrd_name(stem: str) -> str:
    """The Rerun file of the recording ``stem``."""
    return f"{stem}.rrd"
