"""One entry for every export format: :func:`export_table`."""
from __future__ import annotations

from pathlib import Path

from .export import FORMATS, CommandTable, write_commands, write_parquet
from .jaeger import JaegerSettings, write_jaeger


def export_table(table: CommandTable, fmt: str, path: str | Path,
                 jaeger: JaegerSettings | None = None) -> None:
    """Write ``table`` to ``path`` in format ``fmt`` (one of :data:`FORMATS`);
    ``jaeger``: the jaeger format's robot ids and time offset (the table's times must
    already lie on jaeger's grid: ``planner.verification.for_jaeger``)."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; choose from {', '.join(FORMATS)}")
    if fmt == "jaeger":
        write_jaeger(table, path, jaeger)
    elif fmt == "parquet":
        write_parquet(table, path)
    else:
        write_commands(table, path)
